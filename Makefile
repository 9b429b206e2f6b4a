# psdbake developer entry points. `make demo` and `make test` are all a new user needs.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEVSTAMP := $(VENV)/.installed-dev
NODE_DIR := tests/node
NODE_STAMP := $(NODE_DIR)/node_modules/.installed
# Blender (bpy) for tests/test_blender.py, in a venv of its own: bpy 5.0.1 pins numpy<2
BLENDER_VENV := .venv-blender
BLENDER_STAMP := $(BLENDER_VENV)/.installed

.PHONY: demo test test-fast lint fixtures bench quality quality-helpers goldens clean browser blender

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(DEVSTAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev,plots]'
	touch $@ $(STAMP)

$(BLENDER_STAMP): pyproject.toml
	$(PYTHON) -m venv $(BLENDER_VENV)
	$(BLENDER_VENV)/bin/python -m pip install --quiet 'bpy==5.0.1'
	touch $@

$(NODE_STAMP): $(NODE_DIR)/package.json $(NODE_DIR)/package-lock.json
	cd $(NODE_DIR) && npm ci --no-audit --no-fund --loglevel=error
	touch $@

demo: $(STAMP)
	@mkdir -p out
	$(BIN)/psdbake inspect fixtures/elbow/elbow.glb
	$(BIN)/psdbake bake fixtures/elbow/elbow.glb fixtures/elbow/elbow.psd.yaml -o out/elbow_baked.glb --report out/elbow_report.json
	@echo "demo: baked glTF written to out/elbow_baked.glb (report: out/elbow_report.json)"

# Headless Chromium for the preview page tests (Debian's package; needs root and apt-get).
# Never fails: where it cannot be installed, those tests skip and say why.
browser:
	@command -v chromium >/dev/null 2>&1 || { apt-get update -qq >/dev/null 2>&1 && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null 2>&1 && \
	  echo "make: installed chromium (Debian)"; } || \
	  echo "make: chromium missing and not installable here: the browser tests will skip"

# Blender as a Python module (about 1 GB); where it cannot be installed the Blender tests skip.
blender: $(BLENDER_STAMP)

# The whole suite, with derandomized property tests (hypothesis profile `ci`).
test: $(DEVSTAMP) $(NODE_STAMP) browser
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports --no-cache
	$(BIN)/mypy
	HYPOTHESIS_PROFILE=ci $(BIN)/python -m pytest -q

# The in-process subset (no subprocess CLI runs, no Node checkers): the edit-test loop.
test-fast: $(DEVSTAMP)
	HYPOTHESIS_PROFILE=$${HYPOTHESIS_PROFILE:-ci} $(BIN)/python -m pytest -q -m "not slow and not node and not blender"

lint: $(DEVSTAMP)
	$(BIN)/ruff check .

fixtures: $(STAMP)
	$(BIN)/python fixtures/make_fixtures.py

bench: $(DEVSTAMP)
	$(BIN)/python -m bench.run

quality: $(DEVSTAMP)
	$(BIN)/python -m bench.quality

# Helper-joint bake (output.encoding: joints) on Fox, CesiumMan and the procedural rigs.
quality-helpers: $(DEVSTAMP)
	$(BIN)/python -m bench.quality_helpers

# Regenerate the golden bakes in tests/goldens/ (only for an intended change of output:
# see docs/build-systems.md), then review `git diff --stat tests/goldens` and commit.
goldens: $(STAMP)
	$(BIN)/psdbake bake --manifest tests/goldens/manifest.yaml -j 2 --quiet

clean:
	rm -rf $(VENV) $(BLENDER_VENV) $(NODE_DIR)/node_modules out
