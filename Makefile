# Two commands do everything on a fresh machine with Python 3.11:
#   make demo   -- create the virtual environment if needed and run the end-to-end identification demo
#   make test   -- create it if needed and run the whole test suite
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-dev

.PHONY: demo demo-fleet test bench venv clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(PY) examples/sysid_demo.py --out out

demo-fleet: $(STAMP)
	$(VENV)/bin/quadjax simulate --preset crazyflie21 --num 1024 --duration 4 --controller-setpoint 0,0,1 \
		--plot out/demo.png --out out/demo.npz

test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile tests

bench: $(STAMP)
	$(PY) benchmarks/throughput.py
	$(PY) benchmarks/gradients.py
	$(PY) benchmarks/identify.py
	$(PY) benchmarks/trajopt.py

clean:
	rm -rf $(VENV) out .pytest_cache
