"""Opt-in XLA code-generation settings for CPUs.

XLA's CPU backend vectorises for 256-bit registers by default. On CPUs with
AVX-512, asking for 512-bit vectors speeds quadjax's batched rollouts up by
about 25 % (measured on a 2-core AVX-512 Xeon: Euler 58 -> 73, RK4 21 -> 27 M
vehicle-steps/s at N = 4096). The setting changes code generation only, not
the arithmetic (no fast-math), and must be in ``XLA_FLAGS`` before JAX creates
its CPU client, i.e. before the first computation::

    import quadjax as qj
    qj.xla_cpu.tune()      # first thing in the program
"""

from __future__ import annotations

import os

FLAG = "--xla_cpu_prefer_vector_width=512"


def has_avx512() -> bool:
    """True on Linux CPUs that report AVX-512F."""
    try:
        with open("/proc/cpuinfo") as f:
            return any(line.startswith("flags") and " avx512f" in line for line in f)
    except OSError:
        return False


def backends_initialized() -> bool:
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except Exception:  # pragma: no cover - private API moved
        return False


def tune() -> bool:
    """Add the 512-bit vector preference to ``XLA_FLAGS`` when it helps and is still possible.

    Returns True when the flag is (now) in effect. Does nothing when the CPU
    lacks AVX-512, when the user already set ``xla_cpu_prefer_vector_width``,
    or when JAX's backends already exist (then it is too late to change).
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_prefer_vector_width" in flags:
        return FLAG in flags
    if not has_avx512() or backends_initialized():
        return False
    os.environ["XLA_FLAGS"] = (flags + " " + FLAG).strip()
    return True
