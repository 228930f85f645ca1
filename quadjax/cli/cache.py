"""JAX's persistent compilation cache for the command line: a second run of the same command skips most
compilation."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

__all__ = ["CACHE_DIR_ENV", "NO_CACHE_ENV", "add_no_cache", "cache_dir", "enable_compilation_cache"]

#: Environment variables of the persistent compilation cache: its folder, and a switch that turns it off.
CACHE_DIR_ENV = "QUADJAX_CACHE_DIR"
NO_CACHE_ENV = "QUADJAX_NO_CACHE"


def add_no_cache(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--no-cache",
        action="store_true",
        help=f"do not use the persistent compilation cache (also: {NO_CACHE_ENV}=1; location: {CACHE_DIR_ENV})",
    )


def cache_dir() -> Path:
    """Where the CLI keeps JAX's persistent compilation cache: ``$QUADJAX_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/quadjax/jax``, else ``~/.cache/quadjax/jax``."""
    if os.environ.get(CACHE_DIR_ENV):
        return Path(os.environ[CACHE_DIR_ENV])
    base = Path(os.environ["XDG_CACHE_HOME"]) if os.environ.get("XDG_CACHE_HOME") else Path.home() / ".cache"
    return base / "quadjax" / "jax"


def enable_compilation_cache(args: argparse.Namespace) -> Path | None:
    """Turn on JAX's persistent compilation cache for this process (a second run of the same command
    skips most compilation), unless ``--no-cache`` or ``QUADJAX_NO_CACHE=1``; the folder used, or None."""
    if getattr(args, "no_cache", False) or os.environ.get(NO_CACHE_ENV, "") not in ("", "0"):
        return None
    path = cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # an unwritable cache location only costs the speed-up
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # small programs too: many per command
    return path
