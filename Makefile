# Two commands on a fresh machine (see README):  make run   |   make test
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.dpafsa-installed

.PHONY: install run test lint bench reproduce clean

$(STAMP): pyproject.toml requirements.lock
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c requirements.lock -e ".[test]"
	touch $(STAMP)

install: $(STAMP)

# The main job on built-in defaults: the paper's obstacle-rich experiment with DPAF-SA.
run: $(STAMP)
	$(BIN)/dpafsa run paper-obstacles --method dpaf-sa --seed 0 --out runs/paper-obstacles-dpaf-sa

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks

bench: $(STAMP)
	$(BIN)/dpafsa bench

clean:
	rm -rf $(VENV) runs .pytest_cache
