"""The numbers the command line gives on the shared real logs, to compare two versions of quadjax.

A refactoring that should change nothing is checked by running this before and after it::

    python benchmarks/behaviour.py --out before.json      # at the old commit
    python benchmarks/behaviour.py --out after.json --compare before.json

Each case runs one ``quadjax`` subcommand in-process (``identify``, ``evaluate``, ``diagnose``,
``design``, kept short: a few minutes in all on 2 cores) and keeps every number of its JSON
output except wall times. ``--compare`` lists every number that differs by more than ``--rtol``
(relative, default 1e-9: the same code on the same machine gives the same floats) or that the new
run lacks, and exits 1 when any does; numbers only the new run has (new output) are counted apart.
``--no-run`` compares the ``--out`` JSON of an earlier run. The logs are read from ``../shared/data`` (or ``$QUADJAX_SHARED/data``); a case
whose logs are absent is skipped and said.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path

SHARED = Path(os.environ.get("QUADJAX_SHARED") or Path(__file__).resolve().parents[2] / "shared") / "data"
ARPL = SHARED / "arpl-cf21-imu-pwm"
PAD = SHARED / "crazypad-cf21-defects"
NANO = SHARED / "nanobench-cf21-vicon"

#: Keys whose values are timings or paths, not results.
SKIP = ("wall_time_s", "time_s_compile", "compile_s", "source", "path", "elapsed")


def cases(tmp: Path) -> list[tuple[str, list[Path], list[str], Path]]:
    """(name, the logs it needs, the argv, the JSON it writes)."""
    arpl = tmp / "arpl.json"
    nano = tmp / "nano.json"
    out = []
    out.append(
        (
            "identify arpl log15",
            [ARPL / "log15"],
            ["identify", str(ARPL / "log15"), "--mass", "0.027", "--time", "55:70", "--max-iterations", "10"],
            arpl,
        )
    )
    out.append(
        (
            "evaluate arpl log16",
            [ARPL / "log16", arpl],
            ["evaluate", str(ARPL / "log16"), "--mass", "0.027", "--params", str(arpl), "--params", "crazyflie21"],
            tmp / "eval_arpl.json",
        )
    )
    fig8 = NANO / "B3_figure8_medium_rep1.csv"
    out.append(
        (
            "identify nanobench figure-8 medium",
            [fig8],
            [
                "identify",
                str(fig8),
                "--mass",
                "0.027",
                "--time",
                "10:18",
                "--max-iterations",
                "10",
                "--fit",
                "thrust_lin,Ixx,Iyy,tau,delay,torque_bias,velocity_moment",
            ],
            nano,
        )
    )
    circle = NANO / "B2_circle_slow_rep1.csv"
    out.append(
        (
            "evaluate nanobench circle slow",
            [circle, nano],
            ["evaluate", str(circle), "--mass", "0.027", "--params", str(nano), "--time", "10:18"],
            tmp / "eval_nano.json",
        )
    )
    refs = [PAD / "normal" / "E8_log00", PAD / "normal" / "E8_log02"]
    cut = PAD / "cut_M3_3mm" / "E8_log01"
    argv = ["diagnose", str(cut), "--mass", "0.027"]
    for r in refs:
        argv += ["--reference", str(r)]
    out.append(("diagnose crazypad E8 cut M3", [cut, *refs], argv, tmp / "diagnose.json"))
    out.append(
        (
            "design 8 s",
            [],
            ["design", "--duration", "8", "--steps", "10", "--out", str(tmp / "design.csv")],
            tmp / "design.json",
        )
    )
    return out


def numbers(x, prefix: str = "") -> dict:
    """Every number in a JSON document by its path (``a.b[3].c``), timings and paths left out."""
    out: dict = {}
    if isinstance(x, dict):
        for k, v in x.items():
            if any(s in str(k) for s in SKIP):
                continue
            out.update(numbers(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            out.update(numbers(v, f"{prefix}[{i}]"))
    elif isinstance(x, bool) or x is None or isinstance(x, str):
        out[prefix] = x
    elif isinstance(x, (int, float)):
        out[prefix] = float(x)
    return out


def run() -> dict:
    from quadjax.cli import main

    results: dict = {}
    with tempfile.TemporaryDirectory() as d:
        for name, needs, argv, path in cases(Path(d)):
            missing = [p for p in needs if not p.exists()]
            if missing:
                print(f"skip {name}: {missing[0]} is absent", file=sys.stderr)
                continue
            print(f"run  {name}: quadjax {' '.join(argv)}", file=sys.stderr, flush=True)
            code = main([*argv, "--json", str(path), *(["--quiet"] if argv[0] == "identify" else [])])
            results[name] = {"exit": code, **(numbers(json.loads(path.read_text())) if path.exists() else {})}
    return results


def compare(new: dict, old: dict, rtol: float) -> tuple[list[str], list[str]]:
    """The numbers that differ (or that the new run lacks), and those only the new run has (new output)."""
    diffs, added = [], []
    for case in sorted(set(new) | set(old)):
        a, b = new.get(case), old.get(case)
        if a is None or b is None:
            diffs.append(f"{case}: only in {'the old' if a is None else 'the new'} run")
            continue
        added += [f"{case}: {key}" for key in sorted(set(a) - set(b))]
        for key in sorted(b):
            x, y = a.get(key, "<absent>"), b[key]
            if isinstance(x, float) and isinstance(y, float):
                same = (math.isnan(x) and math.isnan(y)) or abs(x - y) <= rtol * max(abs(x), abs(y), 1e-300)
            else:
                same = x == y
            if not same:
                diffs.append(f"{case}: {key}: {y!r} -> {x!r}")
    return diffs, added


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="write the numbers to this JSON")
    ap.add_argument("--compare", type=Path, help="a JSON from an earlier run to compare with")
    ap.add_argument("--rtol", type=float, default=1e-9, help="relative tolerance (default: %(default)s)")
    ap.add_argument("--no-run", action="store_true", help="compare the --out JSON of an earlier run, run nothing")
    args = ap.parse_args()
    if args.no_run:
        results = json.loads(args.out.read_text())
    else:
        results = run()
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=1))
    count = sum(len(v) for v in results.values())
    print(f"{len(results)} case(s), {count} numbers -> {args.out}")
    if args.compare:
        diffs, added = compare(results, json.loads(args.compare.read_text()), args.rtol)
        for line in diffs[:50]:
            print(line)
        if added:
            print(f"{len(added)} number(s) only in the new run (new output), e.g. {added[0]}")
        print(f"{len(diffs)} difference(s) from {args.compare} (rtol {args.rtol:g})")
        sys.exit(1 if diffs else 0)
