# One-command setup: every target installs what it needs into .venv itself.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-all lint reliability bench venv browser clean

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

test: $(STAMP) browser
	$(BIN)/python -m pytest -q -m "not slow"

test-all: $(STAMP) browser
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .

# The fault scenarios of the reliability suite as a table (ARGS="--quick" for a short run).
reliability: $(STAMP)
	cd tests && ../$(BIN)/python -m reliability.report $(ARGS)

# The benchmarks' tables, written to processed/.
bench: $(STAMP)
	$(BIN)/afmpipe bench pulloff
	$(BIN)/afmpipe bench ingest

clean:
	rm -rf $(VENV) build *.egg-info
