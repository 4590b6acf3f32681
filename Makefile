# Set-up and the main entry points. Every target creates .venv when missing.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
MPV    := $(VENV)/bin/mpvbench
STAMP  := $(VENV)/.installed
DEMO   ?= demo-out

.PHONY: demo test lint bench clean browser

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

demo: $(STAMP)
	rm -rf $(DEMO)
	$(MPV) sample $(DEMO)/raw --seed 42
	$(MPV) ingest $(DEMO)/raw --store $(DEMO)/store
	$(MPV) ingest $(DEMO)/raw --store $(DEMO)/store
	$(MPV) query "SELECT system_id, count(*) AS readings, min(ts) AS first_utc, max(ts) AS last_utc, round(max(p_w), 1) AS p_max_w FROM readings GROUP BY 1 ORDER BY 1" --store $(DEMO)/store
	$(MPV) query "SELECT regexp_replace(source_file, '.*/raw/', '') AS file, source_row, reason FROM quarantine WHERE reason NOT LIKE 'not a SENSOR%' ORDER BY 1, 2 LIMIT 12" --store $(DEMO)/store
	$(MPV) query "SELECT system_id, site, tilt_deg, azimuth_deg, module_count, module_wp, ac_power_w FROM systems ORDER BY system_id" --store $(DEMO)/store
	$(MPV) validate --store $(DEMO)/store
	$(MPV) profiles --store $(DEMO)/store --export $(DEMO)/profiles.csv
	$(MPV) query "SELECT system_id, source, fill_reason, count(*) AS intervals, round(sum(e_wh) / 1000, 2) AS e_kwh FROM profiles GROUP BY ALL ORDER BY 1, 2, 3" --store $(DEMO)/store
	$(MPV) simulate examples/demo-study.toml --store $(DEMO)/store --out $(DEMO)/results
	@echo "Report: $$($(MPV) report $(DEMO)/results)"

# headless Chromium for the report's browser test: installed with apt when running as root
browser:
	@if command -v chromedriver >/dev/null 2>&1; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null) \
	  || echo "Note: chromium could not be installed; the headless browser test will be skipped"; \
	else echo "Note: no chromedriver and not root; the headless browser test will be skipped"; fi

test: $(STAMP) browser
	$(VENV)/bin/ruff check mpvbench tests benchmarks
	$(PY) -m pytest --nbmake

lint: $(STAMP)
	$(VENV)/bin/ruff check mpvbench tests benchmarks
	$(VENV)/bin/ruff format --check mpvbench tests benchmarks

bench: $(STAMP)
	$(PY) benchmarks/bench_ingest.py
	$(PY) benchmarks/bench_simulate.py
	$(PY) benchmarks/bench_profiles.py
	$(PY) benchmarks/bench_gapfill.py
	$(PY) benchmarks/bench_hosting.py

clean:
	rm -rf $(DEMO) .pytest_cache build *.egg-info
