# Two commands on a fresh machine (see README):  make run   |   make test
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.dpafsa-installed

.PHONY: install run test lint bench reproduce clean browser docs

$(STAMP): pyproject.toml requirements.lock
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c requirements.lock -e ".[test,docs,mavsdk,quadrotor,envs]"
	$(BIN)/python -m dpafsa.experiments.warmup
	touch $(STAMP)

install: $(STAMP)

# The main job on built-in defaults: the paper's obstacle-rich experiment with DPAF-SA.
run: $(STAMP)
	$(BIN)/dpafsa run paper-obstacles --method dpaf-sa --seed 0 --out runs/paper-obstacles-dpaf-sa

# Headless Chromium for the report's browser test (Debian package; needs root).
browser:
	@command -v chromium >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; \
	  else echo "note: chromium not installed; the browser test will be skipped (apt-get install chromium)"; fi; }

test: $(STAMP) browser
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks examples

bench: $(STAMP)
	$(BIN)/dpafsa bench

reproduce: $(STAMP)
	$(BIN)/dpafsa reproduce --trials 30 --out reproduce

# Reference documentation (mkdocs + mkdocstrings, offline) into site/; warnings are errors.
docs: $(STAMP)
	$(BIN)/mkdocs build --strict --site-dir site

clean:
	rm -rf $(VENV) runs .pytest_cache site
