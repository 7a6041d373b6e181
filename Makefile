# pyactuator: `make demo` and `make test` do all set-up on a fresh Debian machine.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    := demo-output
SUDO   := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: demo test test-all lint ngspice venv bench netlists clean

ngspice:
	@if command -v ngspice >/dev/null 2>&1 && ldconfig -p | grep -q 'libngspice.so.0'; then \
	  echo "ngspice: $$(command -v ngspice) and libngspice.so.0 present"; \
	else \
	  echo "installing Debian packages ngspice libngspice0"; \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq ngspice libngspice0; \
	fi

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

demo: ngspice $(STAMP)
	mkdir -p $(OUT)
	$(VENV)/bin/pyactuator simulate --preset paper-9375x2000x200 --cells 10 --wave square \
	  --amplitude 1.5 --frequency 0.1 --duration 20 --step 1e-3 --solver ngspice \
	  --out $(OUT)/paper-9375.csv --plot $(OUT)/paper-9375.png
	MPLBACKEND=Agg $(PY) examples/run_all.py --out $(OUT)
	@echo "demo written to $(OUT)/"

test: ngspice $(STAMP)
	$(PY) -m pytest -q -m "not slow"

test-all: ngspice $(STAMP)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check pyactuator tests benchmarks examples

bench: ngspice $(STAMP)
	$(PY) benchmarks/run.py

netlists: $(STAMP)
	$(PY) -m pyactuator netlist --refresh-paper netlists

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
