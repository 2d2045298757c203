# Two entry points: `make demo` (set up, then run the embedded benchmark) and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench-scripts system-deps clean

system-deps:
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then \
		if [ "$$(id -u)" = 0 ]; then apt-get update -qq && apt-get install -y -qq libusb-1.0-0; \
		else sudo apt-get update -qq && sudo apt-get install -y -qq libusb-1.0-0; fi; \
	fi

$(STAMP): pyproject.toml setup.py
	$(MAKE) system-deps
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e ".[test,model,dask,video]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/dft demo --out demo_out

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/pytest -n 2 -q

bench-scripts: $(STAMP)
	for f in geometry synth world flow hardset augment eval eval_memory simdets trackers startup; do \
		echo "== benchmarks/bench_$$f.py"; $(BIN)/python benchmarks/bench_$$f.py || exit 1; done

clean:
	rm -rf $(VENV) demo_out bench_out
