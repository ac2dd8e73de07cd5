# The two commands: `make reproduce` and `make test`. Each creates .venv when missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DOCS_STAMP := $(VENV)/.docs-installed

.PHONY: test test-full reproduce lint bench docs clean

# pip shows what it downloads and installs (no --quiet): a first install takes minutes.
$(STAMP): pyproject.toml
	@echo "==> creating the virtual environment $(VENV) (if missing)"
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@echo "==> upgrading pip"
	$(BIN)/python -m pip install --progress-bar on --upgrade pip
	@echo "==> installing ampc and its dev tools into $(VENV) (numpy, scipy, casadi, cvxpy, ...)"
	$(BIN)/python -m pip install --progress-bar on -e ".[dev]"
	touch $(STAMP)
	@echo "==> installed"

# The suite runs on every core (pytest-xdist) with one BLAS thread per worker, so that two
# workers do not oversubscribe a 2-core machine; the same environment wherever it runs.
PYTEST := OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 MPLBACKEND=Agg \
	$(BIN)/python -m pytest -q -p no:cacheprovider -n auto --dist loadgroup

# The fast tier: every guarantee and code path in reduced form (about four minutes on 2 cores).
test: lint
	$(PYTEST) -m "not slow"

# Both tiers: also the long Monte Carlo runs and full-length studies marked `slow`.
test-full: lint
	$(PYTEST)

reproduce: $(STAMP)
	@echo "==> running every thesis experiment into results/ (report: results/report.md)"
	$(BIN)/ampc reproduce --out results

# ruff over every Python file; mypy over the library (its settings: pyproject.toml).
lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks examples
	$(BIN)/mypy src

bench: $(STAMP)
	@echo "==> installing the benchmark extras"
	$(BIN)/python -m pip install -e ".[dev,bench]"
	for b in benchmarks/*.py; do $(BIN)/python $$b || exit 1; done

$(DOCS_STAMP): $(STAMP)
	@echo "==> installing the docs extras (mkdocs, mkdocs-material, mkdocstrings, latex2mathml)"
	$(BIN)/python -m pip install --progress-bar on -e ".[dev,docs]"
	touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	@echo "==> building the documentation site into site/ (warnings are errors)"
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict -f mkdocs.yml --site-dir site

clean:
	rm -rf $(VENV) results .pytest_cache site
