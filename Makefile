# Both targets create and fill .venv on first use; torch's CPU build is installed first so
# that the range in pyproject.toml is already satisfied and no CUDA build is downloaded.
VENV   := .venv
PYTHON := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test test-fast lint bench clean

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PYTHON) -m pip install --quiet --upgrade pip
	$(PYTHON) -m pip install --quiet torch==2.13.0
	$(PYTHON) -m pip install --quiet -e '.[all,dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/agv-rl solve paper-21agv --warm-start ppo --time-limit 30 --out demo-schedule.json

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PYTHON) -m pytest -q

test-fast: $(STAMP)
	$(PYTHON) -m pytest -q -m "not slow"

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

bench: $(STAMP)
	$(PYTHON) benchmarks/cold_start.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
