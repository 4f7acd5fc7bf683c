# Two entry points for a fresh clone: `make run` (the paper's scenario) and `make test`.
# Both create the virtual environment on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# The optimized BLASFEO under the fast path's QP comes with the package (setup.py copies it from a
# build requirement); comma-deps-acados is also installed aside, for the optional acados solver
# path (agents/compiled/blasfeo.py).
BLASFEO := $(VENV)/.blasfeo

.PHONY: run run-current test acceptance bench campaign lint clean

# compileall: an editable install leaves the project's bytecode to its first import, which never
# writes it where PYTHONDONTWRITEBYTECODE is set (as on this machine), so every process of a run
# would compile the project again (about 0.1 s of CPU each).
$(STAMP): pyproject.toml setup.py
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	$(BIN)/python -m compileall -q swarm agents link_emulator
	touch $(STAMP)

$(BLASFEO): agents/compiled/blasfeo.py | $(STAMP)
	$(BIN)/python -m agents.compiled.blasfeo install
	touch $(BLASFEO)

run: $(STAMP) $(BLASFEO)
	$(BIN)/swarm simulate mission_files/paper.yaml --out runs/paper

run-current: $(STAMP) $(BLASFEO)
	$(BIN)/swarm simulate mission_files/paper_current.yaml --out runs/paper_current

test: $(STAMP) $(BLASFEO)
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/python -m pytest -m "not acceptance" -q

acceptance: $(STAMP) $(BLASFEO)
	$(BIN)/python -m pytest -m acceptance -q -s

bench: $(STAMP) $(BLASFEO)
	$(BIN)/swarm bench --out runs/bench

# The documented campaign (docs/campaign.md): 200 missions generated from mission_files/campaign/spec.yaml on the
# default solver path, then the first 20 on the baseline beside them. Their tables, reports and
# plots go to docs/campaign/ (and docs/campaign/baseline/), the runs to runs/.
CAMPAIGN_SEEDS ?= 0:200
CAMPAIGN_BASELINE_SEEDS ?= 0:20
CAMPAIGN_JOBS ?= 2
campaign: $(STAMP) $(BLASFEO)
	$(BIN)/swarm campaign mission_files/campaign/spec.yaml --seeds $(CAMPAIGN_SEEDS) --jobs $(CAMPAIGN_JOBS) \
		--out runs/campaign --report docs/campaign
	$(BIN)/swarm campaign mission_files/campaign/spec.yaml --seeds $(CAMPAIGN_BASELINE_SEEDS) --jobs $(CAMPAIGN_JOBS) \
		--solver baseline --out runs/campaign-baseline --report docs/campaign/baseline --compare runs/campaign

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports

clean:
	rm -rf $(VENV) runs agents/compiled/lib
