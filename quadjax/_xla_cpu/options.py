"""XLA code-generation settings for CPUs (public as :func:`quadjax.compiler_options` and :func:`quadjax.tune_cpu`).

Two mechanisms:

* :func:`compiler_options` -- per-compilation options that
  :func:`quadjax.simulate` passes to XLA by itself (nothing global changes;
  other programs in the process are unaffected). On CPU, for one-stage
  integrators (Euler, semi-implicit Euler), it selects XLA's classic
  elemental emitters (``xla_cpu_use_fusion_emitters=False``): a batched Euler
  step is a dozen-odd small loop fusions, for which they generate faster code
  than the newer MLIR fusion emitters (measured on a 2-core AVX-512 Xeon,
  N = 4096, motor lag, drag and gyroscopics on: 78-92 -> 104-111 M
  vehicle-steps/s). For multi-stage methods (RK4) the fusions are large and
  the classic emitters are 2.5x *slower*, so they are not used there. On
  AVX-512 CPUs it also asks for 512-bit vectors. (With the classic emitters
  :func:`quadjax.simulate` also broadcasts shared parameters to the fleet:
  they vectorise a loop that reads a scalar operand poorly.)
* :func:`tune` -- the same vector-width preference for every computation in
  the process, through ``XLA_FLAGS`` (opt-in, before JAX's first computation).

Options are code generation only: same HLO, no fast-math, IEEE arithmetic
(a test checks that results equal a compilation with XLA's defaults).

XLA's CPU backend vectorises for 256-bit registers by default. On CPUs with
AVX-512, asking for 512-bit vectors speeds quadjax's batched rollouts up by
about 25 % (measured on a 2-core AVX-512 Xeon: Euler 58 -> 73, RK4 21 -> 27 M
vehicle-steps/s at N = 4096). The setting changes code generation only, not
the arithmetic (no fast-math), and must be in ``XLA_FLAGS`` before JAX creates
its CPU client, i.e. before the first computation::

    import quadjax as qj
    qj.tune_cpu()      # first thing in the program

On a multi-core CPU, splitting the host into one XLA device per core and
sharding the vehicle axis over them (:func:`quadjax.shard_vehicles`) runs
the cores on independent halves of the fleet instead of splitting every
small kernel between threads: ``tune_cpu(host_devices=os.cpu_count())``.
"""

from __future__ import annotations

import functools
import os
from typing import Any, Optional

__all__ = [
    "BELOW_AVX512",
    "FLAG",
    "backends_initialized",
    "compiler_options",
    "cpu_has_avx512",
    "has_avx512",
    "max_isa",
    "one_stage",
    "supported",
    "tune",
]

FLAG = "--xla_cpu_prefer_vector_width=512"


@functools.lru_cache(maxsize=None)
def cpu_has_avx512() -> bool:
    """True on Linux CPUs that report AVX-512F."""
    try:
        with open("/proc/cpuinfo") as f:
            return any(line.startswith("flags") and " avx512f" in line for line in f)
    except OSError:
        return False


#: ``--xla_cpu_max_isa`` values below AVX-512 (XLA's names; matched case-insensitively).
BELOW_AVX512 = ("SSE4_2", "AVX", "AVX2")


def max_isa() -> Optional[str]:
    """The instruction set ``XLA_FLAGS`` limits XLA's CPU code to (``--xla_cpu_max_isa=...``), or None."""
    value = None
    for flag in os.environ.get("XLA_FLAGS", "").split():
        if flag.startswith("--xla_cpu_max_isa="):
            value = flag.split("=", 1)[1].strip().upper()
    return value or None


def has_avx512() -> bool:
    """True where XLA may emit AVX-512: the CPU reports AVX-512F and ``XLA_FLAGS`` does not cap the
    instruction set below it (``--xla_cpu_max_isa=AVX2``, which runs the code an AVX2 CPU gets)."""
    return cpu_has_avx512() and max_isa() not in BELOW_AVX512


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
    only added on CPUs with AVX-512, and not where ``XLA_FLAGS`` caps XLA's
    instruction set below it (``--xla_cpu_max_isa=AVX2``).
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


def one_stage(model: Any) -> bool:
    """Whether the model's integrator has one stage (Euler, semi-implicit Euler): the choice of CPU emitter."""
    from quadjax.integrators import get_integrator

    return get_integrator(model.integrator).num_stages == 1


@functools.lru_cache(maxsize=None)
def supported(name: str, value: Any) -> bool:
    """Whether this jaxlib's CPU compiler accepts the option ``name=value`` (compiles a tiny program once)."""
    import jax
    import jax.numpy as jnp

    try:
        x = jax.device_put(jnp.zeros(2, jnp.float32), jax.devices("cpu")[0])
        jax.jit(lambda x: x + 1).lower(x).compile(compiler_options={name: value})
        return True
    except Exception:  # an option this XLA does not know: JaxRuntimeError (INVALID_ARGUMENT)
        return False


def compiler_options(model: Any = None, platform: Optional[str] = None) -> dict[str, Any]:
    """The per-compilation XLA options :func:`quadjax.simulate` uses for ``model``.

    Args:
      model: a :class:`quadjax.Model` (its integrator decides the emitter);
        None for options that do not depend on it.
      platform: the platform the computation runs on (default: JAX's default
        backend). Only ``"cpu"`` gets options; other platforms get ``{}``.

    Returns a dict for ``jax.jit(..., compiler_options=...)``, e.g. to compile
    your own loop around :func:`quadjax.rollout` the same way. Options the
    user already set in ``XLA_FLAGS`` are left to the user, and options this
    jaxlib does not know are dropped. A model with ``impl="plain"`` gets ``{}``.
    """
    if model is not None and model.impl == "plain":
        return {}
    if platform is None:
        import jax

        platform = jax.default_backend()
    if platform != "cpu":
        return {}
    wanted: dict[str, Any] = {}
    if has_avx512():
        wanted["xla_cpu_prefer_vector_width"] = 512
    if model is not None and one_stage(model):
        wanted["xla_cpu_use_fusion_emitters"] = False
    flags = os.environ.get("XLA_FLAGS", "")
    return {k: v for k, v in wanted.items() if k not in flags and supported(k, v)}
