# pierflow: `make reproduce` (the main job), `make test` (what CI runs), `make lab` (the book).
# Each target creates .venv from environment.txt on first use.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: venv test test-package test-notebooks reproduce reproduce-full lab clean-notebooks lint

venv: $(STAMP)

$(STAMP): environment.txt pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r environment.txt
	$(PY) -m ipykernel install --sys-prefix --name python3 >/dev/null
	touch $(STAMP)

# quick mode shrinks every long loop; results are still real runs of the same code
test: $(STAMP)
	PIERFLOW_QUICK=1 MPLBACKEND=Agg $(PY) -m pytest -q -n 2 --dist loadfile tests \
	  --nbmake notebooks --nbmake-timeout=300

test-package: $(STAMP)
	PIERFLOW_QUICK=1 MPLBACKEND=Agg $(PY) -m pytest -q tests

test-notebooks: $(STAMP)
	PIERFLOW_QUICK=1 MPLBACKEND=Agg $(PY) -m pytest -q --nbmake notebooks --nbmake-timeout=300

reproduce: $(STAMP)
	$(PY) -m pierflow reproduce --profile quick

reproduce-full: $(STAMP)
	$(PY) -m pierflow reproduce --profile full

lab: $(STAMP)
	$(VENV)/bin/jupyter lab notebooks

clean-notebooks: $(STAMP)
	$(VENV)/bin/jupyter nbconvert --clear-output --inplace notebooks/*.ipynb

lint: $(STAMP)
	$(VENV)/bin/ruff check pierflow tests
