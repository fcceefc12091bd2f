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
CACHE  ?= out/dataset.h5
MODEL  ?=
POSES  ?=
PORT   ?= 8080
PYTEST_ARGS ?=
# the suite on every core (pytest-xdist); each test module stays on one worker, so its fixtures settle once
XDIST  ?= -n auto --dist loadscope

.PHONY: help setup dataset knn-poses train view render bench test test-fast test-clients clients-env sample-character clean

help:
	@echo "make dataset [CONFIG=configs/tshirt.toml] [KNN=poses/knn.npz] [ARGS='--poses 64']"
	@echo "make knn-poses ANIM=walk.npz [K=64] [KNN_OUT=poses/knn.npz]"
	@echo "make train [DATA=out/dataset.h5] [OUT=out/model.npz]"
	@echo "make view CACHE=out/dataset.h5 [MODEL=out/model.npz] [PORT=8080]"
	@echo "make render CACHE=out/dataset.h5 [POSES=0,5,9] [MODEL=...]"
	@echo "make bench   (GPU: full sweep + scaling -> docs/benchmarks; CPU: a quick run)"
	@echo "make test        (everything CI runs)"
	@echo "make test-fast   (tests not marked integration: 1-2 minutes)"
	@echo "make test-clients (Blender opens the USD cache; its own .venv-clients with bpy, Python 3.11)"

$(STAMP): pyproject.toml
	$(PYTHON) -c 'import sys; assert (3, 10) <= sys.version_info[:2] < (3, 14), "clothgen needs Python 3.10-3.13"'
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

dataset: $(STAMP)
	$(PY) -m pipeline dataset --config $(CONFIG) $(if $(KNN),--knn $(KNN)) $(ARGS)

sample-character: $(STAMP)
	$(PY) -m pipeline export-character --out out/mannequin_unreal.glb --names unreal

walk.npz: | $(STAMP)
	$(PY) -m pipeline walk --out $@

knn-poses: $(STAMP) $(filter walk.npz,$(ANIM))
	$(PY) -m pipeline knn-poses --config $(CONFIG) $(ANIM) --k $(K) --out $(KNN_OUT) $(ARGS)

train: $(STAMP)
	$(PY) -m pipeline train --config $(CONFIG) --data $(DATA) --out $(OUT) $(ARGS)

view: $(STAMP)
	$(PY) -m pipeline view --cache $(CACHE) $(if $(MODEL),--model $(MODEL)) --port $(PORT) $(ARGS)

render: $(STAMP)
	$(PY) -m pipeline render --cache $(CACHE) $(if $(MODEL),--model $(MODEL)) $(if $(POSES),--poses $(POSES)) $(ARGS)

# The viewer test drives Debian's chromium (Playwright cannot download a browser here); install it where we can.
bench: $(STAMP)
	$(PY) -m pipeline bench --config $(CONFIG) $(ARGS)

test: $(STAMP)
	@command -v chromium >/dev/null 2>&1 || chromium_missing=1; \
	if [ -n "$$chromium_missing" ] && [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		echo "installing Debian's chromium for the viewer test"; \
		apt-get install -y -qq chromium >/dev/null 2>&1 || \
		{ apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq chromium >/dev/null 2>&1; } || \
		echo "note: could not install chromium; the browser test will be skipped"; \
	fi
	$(PY) -m pytest $(XDIST) $(PYTEST_ARGS)

test-fast: $(STAMP)
	$(PY) -m pytest $(XDIST) -m "not integration" $(PYTEST_ARGS)

# Blender (the bpy module: Python 3.11 only, numpy 1.x) reads the USD cache in its own environment
CLIENTS_VENV := .venv-clients
CLIENTS_CACHE ?= out/clients/dataset.h5
$(CLIENTS_VENV)/.installed: tests/clients/requirements.txt
	$(PYTHON) -c 'import sys; assert sys.version_info[:2] == (3, 11), "bpy 4.3 needs Python 3.11 (PYTHON=python3.11)"'
	$(PYTHON) -m venv $(CLIENTS_VENV)
	$(CLIENTS_VENV)/bin/python -m pip install --quiet -r tests/clients/requirements.txt
	touch $@

# the tests' fast CPU settings (tests/conftest.py FAST_DATASET): what Blender reads is the point, not the settle
CLIENTS_FAST := --set garment.preview_edge_cm=5.0 --set settle.substeps=10 --set settle.max_frames=150 \
	--set settle.transition_s=0.2 --set drape.max_frames=250 --set stability.retries=0
$(CLIENTS_CACHE): | $(STAMP)
	$(PY) -m pipeline dataset --device cpu --poses 3 --set run.workers=1 $(CLIENTS_FAST) --out $(dir $(CLIENTS_CACHE))

# `make clients-env`: the environment export-unreal writes FBX and Alembic with (Blender's own exporters)
clients-env: $(CLIENTS_VENV)/.installed

# Blender opens our USD cache and re-imports export-unreal's FBX and Alembic (assimp, Debian's assimp-utils, reads
# the FBX too: installed where we can, as chromium is); then Blender builds and exports a character that clothgen
# must read and settle
CLIENTS_UNREAL := $(dir $(CLIENTS_CACHE))unreal
test-clients: $(CLIENTS_VENV)/.installed $(CLIENTS_CACHE)
	@command -v assimp >/dev/null 2>&1 || assimp_missing=1; \
	if [ -n "$$assimp_missing" ] && [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		echo "installing Debian's assimp-utils for the FBX read-back test"; \
		apt-get install -y -qq assimp-utils >/dev/null 2>&1 || \
		{ apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq assimp-utils >/dev/null 2>&1; } || \
		echo "note: could not install assimp-utils; the assimp test will be skipped"; \
	fi
	rm -rf $(CLIENTS_UNREAL)
	$(PY) -m pipeline export-unreal $(CLIENTS_CACHE) --out $(CLIENTS_UNREAL) --keep-frames
	CLOTHGEN_CLIENT_CACHE=$(CLIENTS_CACHE) CLOTHGEN_UNREAL_DIR=$(CLIENTS_UNREAL) $(CLIENTS_VENV)/bin/python -m pytest \
		-p no:cacheprovider tests/clients
	$(PY) -c 'import json, sys; from sim.character import Character; from pipeline.caches.character_export import mannequin_spec; json.dump(mannequin_spec(Character()), open(sys.argv[1], "w"))' $(dir $(CLIENTS_CACHE))mannequin_spec.json
	$(CLIENTS_VENV)/bin/python tests/clients/blender_character.py $(dir $(CLIENTS_CACHE))mannequin_spec.json $(dir $(CLIENTS_CACHE))blender_character.glb
	CLOTHGEN_BLENDER_CHARACTER=$(dir $(CLIENTS_CACHE))blender_character.glb $(PY) -m pytest -p no:cacheprovider tests/test_character_import.py -k blender
	# export-unreal on a cache made on that character: the FBX carries its own joint names and bind pose
	rm -rf $(dir $(CLIENTS_CACHE))character $(CLIENTS_UNREAL)_character
	$(PY) -m pipeline dataset --device cpu --poses 2 --set run.workers=1 $(CLIENTS_FAST) --no-usd \
		--set "character.path='$(dir $(CLIENTS_CACHE))blender_character.glb'" --set "character.body='Body'" \
		--out $(dir $(CLIENTS_CACHE))character --no-progress > /dev/null
	$(PY) -m pipeline export-unreal $(dir $(CLIENTS_CACHE))character/dataset.h5 --out $(CLIENTS_UNREAL)_character \
		--keep-frames
	CLOTHGEN_CLIENT_CACHE=$(dir $(CLIENTS_CACHE))character/dataset.h5 CLOTHGEN_UNREAL_DIR=$(CLIENTS_UNREAL)_character \
		$(CLIENTS_VENV)/bin/python -m pytest -p no:cacheprovider tests/clients/test_unreal_export.py

clean:
	rm -rf $(VENV) $(CLIENTS_VENV) build *.egg-info
