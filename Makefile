# Two commands do everything on a fresh machine with Python 3.11:
#   make demo   -- create the virtual environment if needed and run the end-to-end identification demo
#   make test   -- create it if needed and run the whole test suite
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-dev
# Reinforcement learning (brax) lives in its own environment: the rl extra bounds
# jax below 0.10 (brax 0.14.2's PPO needs jax.device_put_replicated), the default one does not.
RLVENV ?= .venv-rl
RLPY := $(RLVENV)/bin/python
RLSTAMP := $(RLVENV)/.installed-rl
# The default suite's pytest workers: one per CPU this process may use, at least 2 and at most 8, and no more
# than one per 3 GiB of memory (a worker holds its own JAX runtime and compiled programs: 2.5 GB at its peak).
# 2 on a 2-core machine; `make test WORKERS=4` chooses.
WORKERS ?= $(shell $(PYTHON) -c "import os; c = len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else (os.cpu_count() or 2); m = os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES') / 2**30; print(max(2, min(8, c, int(m // 3))))" 2>/dev/null || echo 2)

.PHONY: demo demo-fleet lint test test-core test-suite test-xla test-rl train-hover bench bench-rl venv venv-rl docs docs-serve clean

venv: $(STAMP)

venv-rl: $(RLSTAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

$(RLSTAMP): pyproject.toml
	test -x $(RLPY) || $(PYTHON) -m venv $(RLVENV)
	$(RLPY) -m pip install --quiet --upgrade pip
	$(RLPY) -m pip install --quiet -e ".[rl,test]"
	touch $(RLSTAMP)

demo: $(STAMP)
	$(PY) examples/sysid_demo.py --out out

demo-fleet: $(STAMP)
	$(VENV)/bin/quadjax simulate --preset crazyflie21 --num 1024 --duration 4 --controller-setpoint 0,0,1 \
		--plot out/demo.png --out out/demo.npz

# The whole suite in the default environment (the brax tests skip there), and beside it the
# brax tests (each env step checked against quadjax.rollout there) and the sharded paths in the
# rl environment; simulate's own tests run once, in the default environment. After the default
# environment's install (pip writes quadjax.egg-info here, so the two installs do not overlap), two
# jobs share the cores (make -j2): the core suite in one, the lint, tests/test_xla_cpu.py, the rl
# environment's install and its tests one after the other in the other; where one leaves a core idle
# (pip, a suite's last file) the other uses it. Each target's output is printed whole when it ends.
test:
	$(MAKE) --no-print-directory venv
	$(MAKE) --no-print-directory -j2 --output-sync=target lint test-suite test-xla test-rl

# ruff (configured in pyproject.toml): the code is formatted and passes the linter.
lint: $(STAMP)
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/ruff check .

# The default environment's tests: the suite, then tests/test_xla_cpu.py in a process of its own under XLA's
# default emitters (the suite compiles with the classic ones, tests/conftest.py).
test-core: test-suite test-xla

test-suite: $(STAMP)
	$(PY) -m pytest -q -n $(WORKERS) --dist loadfile --durations=15 tests

test-xla: $(STAMP)
	QUADJAX_TEST_XLA_DEFAULTS=1 $(PY) -m pytest -q -n 2 --dist load tests/test_xla_cpu.py

test-rl: $(RLSTAMP)
	$(RLPY) -m pytest -q -n 2 --dist load tests/test_envs.py tests/test_sharding.py tests/test_export.py

train-hover: $(RLSTAMP)
	$(RLPY) examples/train_hover_ppo.py --out out/ppo

bench: $(STAMP)
	$(PY) benchmarks/throughput.py
	$(PY) benchmarks/gradients.py
	$(PY) benchmarks/identify.py
	$(PY) benchmarks/trajopt.py

# The documentation site (mkdocs-material + mkdocstrings) into site/; the tests build it with --strict.
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(PY) -m mkdocs build --strict

docs-serve: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(PY) -m mkdocs serve

bench-rl: $(RLSTAMP)
	$(RLPY) benchmarks/env_throughput.py

clean:
	rm -rf $(VENV) $(RLVENV) out site .pytest_cache
