"""Opt-in XLA code-generation settings for CPUs.

XLA's CPU backend vectorises for 256-bit registers by default. On CPUs with
AVX-512, asking for 512-bit vectors speeds quadjax's batched rollouts up by
about 25 % (measured on a 2-core AVX-512 Xeon: Euler 58 -> 73, RK4 21 -> 27 M
vehicle-steps/s at N = 4096). The setting changes code generation only, not
the arithmetic (no fast-math), and must be in ``XLA_FLAGS`` before JAX creates
its CPU client, i.e. before the first computation::

    import quadjax as qj
    qj.xla_cpu.tune()      # first thing in the program

On a multi-core CPU, splitting the host into one XLA device per core and
sharding the vehicle axis over them (:func:`quadjax.shard_vehicles`) runs
the cores on independent halves of the fleet instead of splitting every
small kernel between threads: ``tune(host_devices=os.cpu_count())``.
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


def tune(host_devices: int | None = None) -> bool:
    """Add the 512-bit vector preference (and optionally a host device count) to ``XLA_FLAGS``.

    Args:
      host_devices: if given, also ask XLA for this many CPU devices
        (``--xla_force_host_platform_device_count``), for sharding.

    Returns True when the vector flag is (now) in effect. Nothing is changed
    when JAX's backends already exist (then it is too late), and a setting the
    user already made in ``XLA_FLAGS`` is never overridden. The vector flag is
    only added on CPUs with AVX-512.
    """
    if host_devices is not None and (not isinstance(host_devices, int) or host_devices < 1):
        raise ValueError(f"host_devices = {host_devices!r}, expected a positive integer")
    flags = os.environ.get("XLA_FLAGS", "")
    if backends_initialized():
        return FLAG in flags
    extra = []
    if "xla_cpu_prefer_vector_width" not in flags and has_avx512():
        extra.append(FLAG)
    if host_devices is not None and "xla_force_host_platform_device_count" not in flags:
        extra.append(f"--xla_force_host_platform_device_count={host_devices}")
    if extra:
        os.environ["XLA_FLAGS"] = " ".join([flags] + extra).strip()
    return FLAG in os.environ.get("XLA_FLAGS", "")
