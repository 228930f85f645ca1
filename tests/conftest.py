"""Strict defaults for the test suite: float64 and no implicit rank promotion."""

import logging
import os
import re
from pathlib import Path

import jax
import pytest

# XLA's classic CPU emitters for every program the tests compile: the backend compiles about a third faster with
# them than with the MLIR fusion emitters, and most of the suite's time is compilation. Both emit the same IEEE
# arithmetic (no fast-math); quadjax's own choice of emitter is tested under XLA's defaults, in a process of its
# own (tests/test_xla_cpu.py, run so by `make test-core`). QUADJAX_TEST_XLA_DEFAULTS=1 keeps XLA's defaults.
TEST_XLA_FLAG = "--xla_cpu_use_fusion_emitters=false"


def _xla_knows(flag: str) -> bool:
    """Whether this jaxlib's XLA accepts ``flag`` in XLA_FLAGS (it aborts on one it does not know): jaxlib 0.9
    and later do; older ones are asked in a subprocess."""
    import subprocess
    import sys

    import jaxlib

    if tuple(int(x) for x in re.findall(r"\d+", jaxlib.__version__)[:2]) >= (0, 9):
        return True
    probe = [sys.executable, "-c", "import jax.numpy as jnp; jnp.ones(1).block_until_ready()"]
    env = dict(os.environ, XLA_FLAGS=flag, JAX_PLATFORMS="cpu")
    return subprocess.run(probe, env=env, capture_output=True).returncode == 0


_flags = os.environ.get("XLA_FLAGS", "")
if (
    os.environ.get("QUADJAX_TEST_XLA_DEFAULTS", "") != "1"
    and "xla_cpu_use_fusion_emitters" not in _flags
    and _xla_knows(TEST_XLA_FLAG)
):
    os.environ["XLA_FLAGS"] = f"{_flags} {TEST_XLA_FLAG}".strip()

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
# The CLI's persistent compilation cache stays off in the tests run in-process (tests/test_cli.py checks it
# in a subprocess with its own folder): nothing is written to the user's cache.
os.environ["QUADJAX_NO_CACHE"] = "1"
# The test processes share one persistent compilation cache of their own, in this checkout's .pytest_cache (both
# xdist workers and the next run load a program another has compiled instead of compiling it again: most of the
# suite's time is compilation). QUADJAX_TEST_CACHE=0 turns it off; QUADJAX_TEST_CACHE=DIR puts it elsewhere.
_TEST_CACHE = os.environ.get("QUADJAX_TEST_CACHE", "")
if _TEST_CACHE != "0":
    jax.config.update(
        "jax_compilation_cache_dir",
        _TEST_CACHE or str(Path(__file__).resolve().parents[1] / ".pytest_cache" / "jax"),
    )
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    # The Python processes the tests start (brax PPO runs, the training example, the two-process fleet) read the
    # same folder from the environment: PPO's reproducibility run loads what the first run compiled.
    os.environ["JAX_COMPILATION_CACHE_DIR"] = jax.config.jax_compilation_cache_dir
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.2"

SHARED = Path(os.environ.get("QUADJAX_SHARED", Path(__file__).resolve().parents[2] / "shared"))


@pytest.fixture
def shared_data() -> Path:
    """The folder of real Crazyflie data, or a skip when this checkout has none."""
    path = SHARED / "data"
    if not path.is_dir():
        pytest.skip(f"real-data folder {path} is absent (it ships beside the repository, not in it)")
    return path


@pytest.fixture
def nanobench(shared_data) -> Path:
    """The folder of NanoBench's Crazyflie 2.1 flights under Vicon, or a skip when the shared data lack them."""
    path = shared_data / "nanobench-cf21-vicon"
    if not sorted(path.glob("*.csv")):
        pytest.skip(f"{path} holds no NanoBench CSV (the flights ship beside the repository, not in it)")
    return path


# QUADJAX_COMPILE_REPORT=FILE: each test's time spent compiling (tracing, lowering and XLA backend compiles),
# appended to FILE as "seconds<TAB>compiles<TAB>test id" lines, to see which tests pay for compilation; and each
# XLA compilation as "seconds<TAB>program<TAB>test id" in FILE.programs, to see which programs do.
_COMPILE_REPORT = os.environ.get("QUADJAX_COMPILE_REPORT")
_compile_time = [0.0, 0]
_programs: list = []


def _on_duration(event: str, duration: float, **_) -> None:
    if event.startswith("/jax/core/compile/"):
        _compile_time[0] += duration
        _compile_time[1] += event.endswith("backend_compile_duration")


class _ProgramLog(logging.Handler):
    """Collects jax's "Finished XLA compilation of NAME in S sec" records (jax_log_compiles)."""

    PATTERN = re.compile(r"Finished XLA compilation of (\S+) in ([0-9.eE+-]+) sec")

    def emit(self, record: logging.LogRecord) -> None:
        m = self.PATTERN.search(record.getMessage())
        if m:
            _programs.append((float(m.group(2)), m.group(1)))


if _COMPILE_REPORT:
    jax.monitoring.register_event_duration_secs_listener(_on_duration)
    jax.config.update("jax_log_compiles", True)
    logging.getLogger("jax").addHandler(_ProgramLog(level=logging.DEBUG))

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        _compile_time[:] = [0.0, 0]
        _programs.clear()
        yield
        with open(_COMPILE_REPORT, "a") as f:
            f.write(f"{_compile_time[0]:.2f}\t{_compile_time[1]}\t{item.nodeid}\n")
        with open(_COMPILE_REPORT + ".programs", "a") as f:
            f.writelines(f"{sec:.3f}\t{name}\t{item.nodeid}\n" for sec, name in _programs)
