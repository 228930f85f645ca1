"""quadjax's code generation for XLA's CPU backend: every CPU-specific trick, behind one door.

The core (:mod:`quadjax.simulation`) asks this package four questions and
otherwise runs the plain step of :mod:`quadjax.stepping`:

* :func:`fences` -- does :func:`quadjax.step` run :func:`fenced_step` (a
  batched multi-stage step behind a conditional XLA cannot fold)?
* :func:`compiler_options` -- the per-compilation XLA options of
  :func:`quadjax.simulate` (public as :func:`quadjax.compiler_options`);
* :func:`classic_emitters` -- do those options select XLA's classic
  emitters, for which :func:`quadjax.simulate` broadcasts shared parameters
  to the fleet?
* :func:`pairs_steps` -- does :func:`quadjax.simulate` run held commands with
  :func:`paired_loop` (two steps per loop iteration)?

Whether any of it applies is the model's explicit choice, ``Model.impl``:
``"auto"`` (the default) where JAX's default backend is the CPU, ``"xla_cpu"``
always, ``"plain"`` never. Every trick computes the same arithmetic as the
plain step, with the same derivatives; tests/test_xla_cpu.py checks each
against it. :func:`tune` (public as :func:`quadjax.tune_cpu`) sets the
process-wide vector width. What each trick measured is on the performance
page of the documentation and in the docstrings here.
"""

from __future__ import annotations

from typing import Any

import jax

from quadjax._xla_cpu.fenced import FENCE_MIN_BATCH, fenced_step
from quadjax._xla_cpu.options import (
    FLAG,
    backends_initialized,
    compiler_options,
    cpu_has_avx512,
    has_avx512,
    max_isa,
    one_stage,
    supported,
    tune,
)
from quadjax._xla_cpu.paired import paired_loop

#: The smallest number of vehicles per device for which :func:`quadjax.simulate` pairs the steps of a
#: held-command loop: smaller batches run their one-step loop on one thread with little overhead per
#: step (Euler, classic emitters, M vehicle-steps/s one-step / paired: N = 128: 109 / 46, 192: 29 / 44,
#: 4096: 115 / 154).
PAIRED_MIN_BATCH = 129


def active(model: Any) -> bool:
    """Whether ``model`` uses the CPU code generation: ``Model.impl`` ``"xla_cpu"``, or ``"auto"`` on a CPU."""
    return model.impl == "xla_cpu" or (model.impl == "auto" and jax.default_backend() == "cpu")


def fences(model: Any) -> bool:
    """Whether :func:`quadjax.step` runs :func:`fenced_step`: multi-stage integrators (RK4, ...) only."""
    return active(model) and not one_stage(model)


def classic_emitters(options: dict) -> bool:
    """Whether compiler ``options`` select XLA's classic CPU emitters.

    They vectorise a loop that reads a scalar operand poorly (Euler with shared
    parameters and drag: 83 vs 110 M vehicle-steps/s at N = 4096), so for them
    :func:`quadjax.simulate` broadcasts shared parameters to the fleet first.
    Decided from the options even when an outer ``jit`` compiles (with the same
    options, e.g. ``quadjax.compiler_options(model)``).
    """
    return options.get("xla_cpu_use_fusion_emitters") is False


def pairs_steps(options: dict, vehicles_per_device: int) -> bool:
    """Whether :func:`quadjax.simulate` runs held commands with :func:`paired_loop` (see :data:`PAIRED_MIN_BATCH`)."""
    return classic_emitters(options) and vehicles_per_device >= PAIRED_MIN_BATCH


__all__ = [
    "FENCE_MIN_BATCH",
    "FLAG",
    "PAIRED_MIN_BATCH",
    "active",
    "backends_initialized",
    "classic_emitters",
    "compiler_options",
    "cpu_has_avx512",
    "fenced_step",
    "fences",
    "has_avx512",
    "max_isa",
    "one_stage",
    "paired_loop",
    "pairs_steps",
    "supported",
    "tune",
]
