"""Dataset orchestration: plan a run, settle its poses (in this process, worker processes or a GPU stream), summarise."""
