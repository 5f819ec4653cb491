# One-command setup: every target installs what it needs into .venv itself.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-all lint reliability bench venv browser docs clean

venv: $(STAMP)

# Reinstall only when pyproject.toml changed (the stamp is older than it).
$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	$(BIN)/python -m ipykernel install --sys-prefix --name python3 >/dev/null
	@touch $(STAMP)

# The main job: both sides into one store. The demo session through every quasi-static step, two
# small sessions of other roughnesses, probes and temperatures beside it (a study of three), the
# Kelvin test across them (the study figure), the paper's impact sweep (v0 x film thickness x
# M5/M50), then the combined notebook executed on that store into processed/ (outputs saved there;
# the committed notebook is never modified).
DEMO_STORE := processed/store.nc
NOTEBOOK   := workflows/combined_analysis.ipynb
demo: $(STAMP)
	$(BIN)/impact sweep --store $(DEMO_STORE) --name paper --no-progress \
	    --v0 lin:0.2:2.0:10 --delta "100 um,200 um,500 um,1 mm" --liquid M5,M50
	$(BIN)/afmpipe run raw_data/demo_session --store $(DEMO_STORE) --report processed/report
	$(BIN)/afmpipe run raw_data/demo_smooth --store $(DEMO_STORE) --report processed/report/demo_smooth
	$(BIN)/afmpipe run raw_data/demo_rough --store $(DEMO_STORE) --report processed/report/demo_rough
	$(BIN)/afmpipe study $(DEMO_STORE) --out processed/report/study
	AFMPIPE_STORE=$(abspath $(DEMO_STORE)) AFMPIPE_SESSION=synthetic-sio2-glass \
	    $(BIN)/jupyter-execute --timeout=600 --output=../processed/combined_analysis $(NOTEBOOK)
	@echo "study figure: processed/report/study/rhc_vs_roughness.png (report: processed/report/study/study.html)"
	@echo "combined notebook, executed: processed/combined_analysis.ipynb (figures in processed/notebook/)"

# The browser of the report's gallery test: Debian's chromium, installed when root and absent. A
# machine without apt or root skips the browser test instead (it says so).
browser:
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 \
	    && (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
	    || echo "chromium not installed (no root or apt): the gallery's browser test will skip"; }

# On every core (pytest-xdist): one worker per core, a test file's tests on one worker so its
# module-scoped fixtures (stores built by `afmpipe run`) are built once.
XDIST := -n auto --dist loadfile

test: $(STAMP) browser
	$(BIN)/python -m pytest -q $(XDIST) -m "not slow"

test-all: $(STAMP) browser
	$(BIN)/python -m pytest -q $(XDIST)

lint: $(STAMP)
	$(BIN)/ruff check .

# The wheel and the sdist a lab installs (pip install dist/afmpipe-*.whl), and the wheel's contents.
.PHONY: dist wheel-test
dist: $(STAMP)
	rm -rf dist
	$(BIN)/python -m build --outdir dist
	$(BIN)/python -m zipfile -l dist/*.whl

# The wheel installed into fresh venvs outside the checkout and used there (the slow variant installs
# every dependency from the registry); prints the wheel's contents and what the installed commands said.
wheel-test: $(STAMP)
	$(BIN)/python -m pytest -q -s -m "slow or not slow" tests/test_packaging.py

# The fault scenarios of the reliability suite as a table (ARGS="--quick" for a short run).
reliability: $(STAMP)
	cd tests && ../$(BIN)/python -m reliability.report $(ARGS)

# The benchmarks' tables, written to processed/.
bench: $(STAMP)
	$(BIN)/afmpipe bench pulloff
	$(BIN)/afmpipe bench ingest

# The documentation site (docs/_build/html), warnings as errors. The docs extra is installed into .venv
# once (its own stamp, refreshed when pyproject.toml changes); the generated pages (manifest, store
# schema, CLI, the tutorial's run) are written by docs/_ext/afmdocs.py when the build starts.
DOCS_STAMP := $(VENV)/.installed-docs
$(DOCS_STAMP): $(STAMP) pyproject.toml
	$(BIN)/python -m pip install --quiet -e ".[test,docs]"
	@touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	$(BIN)/sphinx-build -W --keep-going -b html docs docs/_build/html
	@echo "documentation: docs/_build/html/index.html"

clean:
	rm -rf $(VENV) build *.egg-info docs/_build docs/generated docs/api
