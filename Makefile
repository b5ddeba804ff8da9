# dg3dlab — `make demo` and `make test` set up .venv (idempotently) and run.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.dg3dlab-installed
TORCH  := torch==2.13.0

.PHONY: setup demo test lab clean samples book

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/system_deps.sh
	bash scripts/system_deps.sh
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check $(TORCH)
	$(PY) -m pip install -q --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

demo: setup
	$(VENV)/bin/dg3dlab demo --out out/demo

test: setup
	$(PY) -m pytest -q --durations=15

# every notebook executed into an offline HTML site in out/book/ (docs/notebooks.md);
# `make book SMOKE=1` runs them in smoke mode (DG3DLAB_SMOKE=1), as CI does
book: setup
	$(PY) scripts/build_book.py $(if $(filter 1,$(SMOKE)),--smoke) --out out/book

lab: setup
	$(VENV)/bin/jupyter lab notebooks/

samples: setup
	$(VENV)/bin/dg3dlab samples --out data_samples

clean:
	rm -rf out .pytest_cache
