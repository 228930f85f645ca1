"""Shared pieces of the benchmark scripts: XLA options, timing, JSON output."""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any, Callable

import numpy as np

import quadjax as qj

#: ``--max-isa`` values (XLA's names for ``--xla_cpu_max_isa``).
ISAS = ("SSE4_2", "AVX", "AVX2", "AVX512", "AVX512_VNNI", "AVX512_BF16", "AMX")


def add_xla_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--default-xla",
        action="store_true",
        help="do not apply quadjax.tune_cpu() nor quadjax's per-compilation options",
    )
    parser.add_argument(
        "--devices",
        type=int,
        default=1,
        help="split the CPU into this many XLA devices and shard the vehicles over them (default: %(default)s)",
    )
    parser.add_argument(
        "--max-isa",
        choices=ISAS,
        type=str.upper,
        help="cap XLA's CPU code at this instruction set (--xla_cpu_max_isa): AVX2 on an AVX-512 CPU runs the "
        "code an AVX2 CPU gets, and quadjax then does not ask for 512-bit vectors",
    )


def apply_xla_arguments(args: argparse.Namespace) -> None:
    """Set XLA_FLAGS from the arguments (before JAX's first computation) and print them."""
    if args.max_isa and "xla_cpu_max_isa" not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --xla_cpu_max_isa={args.max_isa}").strip()
    if not args.default_xla:
        qj.tune_cpu(host_devices=args.devices if args.devices > 1 else None)
    elif args.devices > 1 and "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        flag = f"--xla_force_host_platform_device_count={args.devices}"
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + flag).strip()
    print(
        f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}"
        + ("" if args.default_xla else "; quadjax's per-compilation options: quadjax.compiler_options(model)")
    )


def compiler_options(model: Any, default_xla: bool = False) -> dict[str, Any]:
    """quadjax's per-compilation XLA options for ``model`` ({} with ``--default-xla``)."""
    return {} if default_xla else qj.compiler_options(model)


def compile_and_time(fn: Callable, args: tuple, repeats: int, compiler_options: dict | None = None) -> dict[str, Any]:
    """Compile ``jax.jit(fn)`` for ``args`` (timed apart), warm up once, then take the best of ``repeats``.

    ``compiler_options`` go to this (top-level) compilation; a
    :func:`quadjax.simulate` called inside ``fn`` compiles with them.
    """
    import jax

    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile(compiler_options=compiler_options or None)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    first_s = time.perf_counter() - t0
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t0)
    return {"compile_s": compile_s, "first_call_s": compile_s + first_s, "run_s": best, "out": out}


def write_json(path: str | None, obj: Any) -> None:
    if path:
        with open(path, "w") as f:
            json.dump(obj, f, indent=2)
