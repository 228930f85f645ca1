"""quadjax.timing.CompileClock: JAX's compilation spans taken out of a wall time, counted once each."""

import time

import jax
import jax.numpy as jnp
import pytest

from quadjax.timing import CompileClock


def _fresh_function():
    # A new function object each time: jit compiles it anew (a nested jit traces inside the outer trace).
    inner = jax.jit(lambda x: jnp.sin(x) @ jnp.cos(x).T)

    @jax.jit
    def f(x):
        return jnp.sum(inner(x) + inner(2 * x))

    return f


def test_compile_time_is_split_from_run_time():
    f, x = _fresh_function(), jnp.ones((64, 64))
    with CompileClock() as clock:
        f(x).block_until_ready()  # traces and compiles, then runs
        time.sleep(0.2)  # neither compiling nor excluded: run time
    s = clock.split()
    assert s["compile_s"] > 0.0
    assert s["run_s"] >= 0.2 - 1e-3
    assert s["excluded_s"] == 0.0
    # The three parts add up to the wall time, and nested spans (the inner trace in the outer) count once.
    assert s["compile_s"] + s["run_s"] + s["excluded_s"] == pytest.approx(s["wall_s"], abs=1e-9)
    assert s["compile_s"] <= s["wall_s"]
    # Called again, the compiled function records no compilation.
    with CompileClock() as again:
        f(x).block_until_ready()
    assert again.compile_s == 0.0 and again.run_s == pytest.approx(again.wall_s)


def test_compilation_inside_an_excluded_stretch_counts_there():
    f, x = _fresh_function(), jnp.ones((32, 32))
    with CompileClock() as clock:
        with clock.excluded():
            f(x).block_until_ready()
        mid = clock.split(time.time())
        time.sleep(0.05)
    s = clock.split()
    assert s["compile_s"] == 0.0 and s["excluded_s"] > 0.0
    assert s["run_s"] >= 0.05 - 1e-3
    assert mid["wall_s"] <= s["wall_s"] and mid["excluded_s"] == pytest.approx(s["excluded_s"])


def test_clocks_nest_and_an_unstarted_clock_says_so():
    f, x = _fresh_function(), jnp.ones((16, 16))
    with CompileClock() as outer:
        with CompileClock() as inner:
            f(x).block_until_ready()
    assert inner.compile_s > 0.0 and outer.compile_s >= inner.compile_s
    with pytest.raises(RuntimeError, match="not started"):
        CompileClock().split()
