# psdbake developer entry points. `make demo` and `make test` are all a new user needs.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEVSTAMP := $(VENV)/.installed-dev
NODE_DIR := tests/node
NODE_STAMP := $(NODE_DIR)/node_modules/.installed
# The Python toolchain, locked: exact versions of everything `make test` installs (the
# runtime dependencies, the dev and plots extras, and pip/setuptools themselves), made by
# `make lock` from the ranges in pyproject.toml. tests/test_lock.py fails when the two disagree.
LOCK   := requirements-dev.txt
UV_VERSION := 0.13.15
# What the build backend needs (pyproject's [build-system] requires) and pip, locked too:
# the package is installed without build isolation so that nothing unlocked is fetched.
BUILD_TOOLS := pip 'setuptools>=68'
LATEST := .venv-latest

# Blender (bpy) for tests/test_blender.py, in a venv of its own: bpy 5.0.1 requires numpy<2,
# which would downgrade the suite's numpy; its lock is requirements-blender.txt (make lock).
BLENDER_VENV := .venv-blender
BLENDER_STAMP := $(BLENDER_VENV)/.installed
BLENDER_LOCK := requirements-blender.txt

.PHONY: demo test test-fast test-latest lint lock fixtures bench quality quality-helpers goldens clean browser blender

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet $$(grep -E '^pip==' $(LOCK))

# The demo environment: the runtime and the plots extra (every command of the README's
# table runs in it), at the locked versions.
$(STAMP): pyproject.toml $(LOCK) | $(BIN)/python
	$(BIN)/python -m pip install --quiet $$(grep -E '^(setuptools|wheel)==' $(LOCK))
	$(BIN)/python -m pip install --quiet --no-build-isolation -c $(LOCK) -e '.[plots]'
	touch $@

# The test environment: exactly the lock, then psdbake itself without resolving anything.
$(DEVSTAMP): pyproject.toml $(LOCK) | $(BIN)/python
	$(BIN)/python -m pip install --quiet -r $(LOCK)
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	$(BIN)/python -m pip check
	touch $@ $(STAMP)

$(BLENDER_STAMP): $(BLENDER_LOCK)
	$(PYTHON) -m venv $(BLENDER_VENV)
	$(BLENDER_VENV)/bin/python -m pip install --quiet -r $(BLENDER_LOCK)
	touch $@

# Refresh the lock after a change of pyproject.toml's ranges (or to move to newer releases
# on purpose), then run `make test` and commit both files.
lock: | $(BIN)/python
	$(BIN)/python -m pip install --quiet uv==$(UV_VERSION)
	printf '%s\n' $(BUILD_TOOLS) | $(BIN)/uv pip compile pyproject.toml - --extra dev \
	  --extra plots --universal --python-version 3.11 --quiet -o $(LOCK)
	printf 'bpy==5.0.1\n' | $(BIN)/uv pip compile - --python-version 3.11 --quiet \
	  -o $(BLENDER_LOCK)

$(NODE_STAMP): $(NODE_DIR)/package.json $(NODE_DIR)/package-lock.json
	cd $(NODE_DIR) && npm ci --no-audit --no-fund --loglevel=error
	touch $@

demo: $(STAMP)
	@mkdir -p out
	$(BIN)/psdbake inspect fixtures/elbow/elbow.glb
	$(BIN)/psdbake bake fixtures/elbow/elbow.glb fixtures/elbow/elbow.psd.yaml -o out/elbow_baked.glb --report out/elbow_report.json
	@echo "demo: baked glTF written to out/elbow_baked.glb (report: out/elbow_report.json)"
	@echo "demo: the two warnings are expected: the fixture's twist_90 and flex_90_twist_45 sculpts"
	@echo "      sit at twists its only clip (Flex, a bend) never reaches, so the baked curves drive"
	@echo "      them little or not at all (live drivers do: psdbake pose --drive); psdbake says so."

# Headless Chromium for the preview page tests (Debian's package; needs root and apt-get).
# Never fails: where it cannot be installed, those tests skip and say why.
browser:
	@command -v chromium >/dev/null 2>&1 || { apt-get update -qq >/dev/null 2>&1 && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null 2>&1 && \
	  echo "make: installed chromium (Debian)"; } || \
	  echo "make: chromium missing and not installable here: the browser tests will skip"

# Blender as a Python module (bpy, about 1 GB, locked in requirements-blender.txt) for
# tests/test_blender.py. Never fails: where it cannot be installed, those tests skip.
blender:
	@$(MAKE) --no-print-directory $(BLENDER_STAMP) || \
	  echo "make: bpy not installable here: the Blender tests will skip"

# The whole suite, with derandomized property tests (hypothesis profile `ci`).
test: $(DEVSTAMP) $(NODE_STAMP) browser blender
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports --no-cache
	$(BIN)/mypy
	HYPOTHESIS_PROFILE=ci $(BIN)/python -m pytest -q
	node --test runtime/js/test/

# The in-process subset (no subprocess CLI runs, no Node checkers): the edit-test loop.
test-fast: $(DEVSTAMP)
	HYPOTHESIS_PROFILE=$${HYPOTHESIS_PROFILE:-ci} $(BIN)/python -m pytest -q -m "not slow and not node and not blender"

# The newest releases within pyproject.toml's ranges (not the lock), in a venv of their own:
# finds on purpose the break a user who installs psdbake today would meet. Not run by CI.
test-latest:
	rm -rf $(LATEST)
	$(PYTHON) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install --quiet --upgrade pip
	$(LATEST)/bin/python -m pip install --quiet --upgrade --upgrade-strategy eager -e '.[dev,plots]'
	$(LATEST)/bin/python -m pip list --format=freeze > $(LATEST)/versions.txt
	PSDBAKE_UNLOCKED=1 HYPOTHESIS_PROFILE=$${HYPOTHESIS_PROFILE:-ci} $(LATEST)/bin/python -m pytest -q -m "not slow and not node and not blender"

lint: $(DEVSTAMP)
	$(BIN)/ruff check .

fixtures: $(STAMP)
	$(BIN)/python fixtures/make_fixtures.py

bench: $(DEVSTAMP)
	$(BIN)/python -m bench.run
	node bench/runtime_js.mjs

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
	rm -rf $(VENV) $(LATEST) $(BLENDER_VENV) $(NODE_DIR)/node_modules out
