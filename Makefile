# Two entry points for a fresh clone: `make run` (the paper's scenario) and `make test`.
# Both create the virtual environment on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run run-current test acceptance bench lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	$(BIN)/python -m agents.blasfeo install
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/swarm simulate mission_files/paper.yaml --out runs/paper

run-current: $(STAMP)
	$(BIN)/swarm simulate mission_files/paper_current.yaml --out runs/paper_current

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -m "not acceptance" -q

acceptance: $(STAMP)
	$(BIN)/python -m pytest -m acceptance -q -s

bench: $(STAMP)
	$(BIN)/swarm bench --out runs/bench

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) runs
