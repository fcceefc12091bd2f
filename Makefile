# clothgen: every target creates .venv and installs the pinned dependencies on first use.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
CONFIG ?= configs/tshirt.toml
ARGS   ?=
ANIM   ?= walk.npz
K      ?= 64
KNN_OUT ?= poses/knn.npz
DATA   ?= out/dataset.h5
OUT    ?= out/model.npz
PYTEST_ARGS ?=

.PHONY: help setup dataset knn-poses train test clean

help:
	@echo "make dataset [CONFIG=configs/tshirt.toml] [KNN=poses/knn.npz] [ARGS='--poses 64']"
	@echo "make knn-poses ANIM=walk.npz [K=64] [KNN_OUT=poses/knn.npz]"
	@echo "make train [DATA=out/dataset.h5] [OUT=out/model.npz]"
	@echo "make test"

$(STAMP): pyproject.toml
	$(PYTHON) -c 'import sys; assert (3, 10) <= sys.version_info[:2] < (3, 14), "clothgen needs Python 3.10-3.13"'
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

dataset: $(STAMP)
	$(PY) -m pipeline dataset --config $(CONFIG) $(if $(KNN),--knn $(KNN)) $(ARGS)

walk.npz: | $(STAMP)
	$(PY) -m pipeline walk --out $@

knn-poses: $(STAMP) $(filter walk.npz,$(ANIM))
	$(PY) -m pipeline knn-poses --config $(CONFIG) $(ANIM) --k $(K) --out $(KNN_OUT) $(ARGS)

train: $(STAMP)
	$(PY) -m pipeline train --config $(CONFIG) --data $(DATA) --out $(OUT) $(ARGS)

test: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS)

clean:
	rm -rf $(VENV) build *.egg-info
