"""Orchestration: config, dataset runs, caches (HDF5, USD), training hand-off, evaluation, CLI."""
