"""Flag types and flag groups the subcommands share: numbers with a range, ``NAME=VALUE`` pairs, time
ranges, the output paths (``--out``, ``--json``, ``--plot``), checked before any work starts."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
from typing import Any, Sequence

__all__ = [
    "OUTPUT_FLAGS",
    "add_outputs",
    "check_outputs",
    "count",
    "floats",
    "in_range",
    "pairs",
    "positive",
    "time_ranges",
    "write_outputs",
]


def floats(text: str, n: int, name: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name} = {text!r}: expected {n} comma-separated numbers") from None
    if len(vals) != n:
        raise argparse.ArgumentTypeError(f"{name} = {text!r}: expected {n} comma-separated numbers, got {len(vals)}")
    if not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"{name} = {text!r}: expected {n} finite numbers (no nan or inf)")
    return vals


def positive(kind):
    def parse(text: str):
        v = kind(text)
        if not (v > 0 and math.isfinite(v)):
            raise argparse.ArgumentTypeError(f"{text!r}: expected a positive finite number")
        return v

    return parse


def in_range(lo: float, hi: float, *, hi_open: bool = True):
    """A float in [lo, hi) (or [lo, hi]), for flags with a physical range."""

    def parse(text: str):
        v = float(text)
        if not (lo <= v and (v < hi if hi_open else v <= hi)):
            raise argparse.ArgumentTypeError(f"{text!r}: expected a number in [{lo:g}, {hi:g}{')' if hi_open else ']'}")
        return v

    return parse


def count(text: str) -> int:
    """A whole number >= 0."""
    v = int(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number >= 0")
    return v


def pairs(parser: argparse.ArgumentParser, items: Sequence[str], flag: str, number: bool) -> dict:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name or not value:
            parser.error(f"{flag} {item!r}: expected NAME=VALUE")
        if number:
            try:
                out[name.strip()] = float(value)
            except ValueError:
                parser.error(f"{flag} {item!r}: {value!r} is not a number")
        else:
            out[name.strip()] = value.strip()
    return out


def time_ranges(parser: argparse.ArgumentParser, items: Sequence[str], num_logs: int) -> list:
    """``START:STOP`` (every log) or ``K@START:STOP`` (log K alone, 1-based) -> identify's time_ranges."""
    ranges = []
    for item in items:
        log, sep, span = item.rpartition("@")
        try:
            a, b = (float(v) for v in span.split(":"))
            k = int(log) if sep else None
        except ValueError:
            parser.error(f"--time {item!r}: expected START:STOP or K@START:STOP (K: the log's number, from 1)")
        if not b > a:
            parser.error(f"--time {item!r}: STOP must be after START")
        if k is not None and not 1 <= k <= num_logs:
            parser.error(f"--time {item!r}: log {k} does not exist ({num_logs} log(s) given)")
        ranges.append((a, b) if k is None else (k - 1, a, b))
    return ranges


#: The output-path flags of every subcommand (``--out``, ``--json``, ``--plot``): one meaning each.
OUTPUT_FLAGS = ("out", "json", "plot")


def add_outputs(parser: argparse.ArgumentParser, **helps: str) -> None:
    """The output-path flags a subcommand writes, each with its help (``out=``, ``json=``, ``plot=``)."""
    for flag in OUTPUT_FLAGS:
        if flag in helps:
            parser.add_argument(f"--{flag}", type=Path, help=helps[flag])


def check_outputs(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Check every output path before any work starts: not a folder, no file in the way, writable.

    A missing parent folder is created (as the writers would), so that a path that cannot be written
    fails now, not after a fit or an optimisation has run.
    """
    for flag in OUTPUT_FLAGS:
        path = getattr(args, flag, None)
        if path is None:
            continue
        path = Path(path)
        if path.is_dir():
            parser.error(f"--{flag} {path}: is a folder; expected a file name")
        parent = path.parent
        blocker = next((a for a in [parent, *parent.parents] if a.exists() and not a.is_dir()), None)
        if blocker is not None:
            parser.error(f"--{flag} {path}: {blocker} is a file, not a folder")
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            parser.error(f"--{flag} {path}: cannot create the folder {parent}: {e.strerror or e}")
        if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
            parser.error(f"--{flag} {path}: not writable")


def write_outputs(args: argparse.Namespace, data: dict, plot: Any) -> None:
    """``--json`` (``data``) and ``--plot`` (``plot(path)``) where asked for, each said."""
    if args.json:
        import json

        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(data, indent=1))
        print(f"wrote {args.json}")
    if args.plot:
        plot(args.plot)
        print(f"wrote {args.plot}")
