"""Fuzz the log readers and the command line's argument checks.

    python benchmarks/fuzz.py                    # 10 000 reader cases, 2 000 command lines
    python benchmarks/fuzz.py --cases 500 --cli 200 --seed 3

The invariant is the same everywhere: a clear error or a correct result, never a traceback, a hang or a
silent NaN.

* Readers (:func:`quadjax.sysid.logs.load_log`): valid Crazyflie micro-SD logs (format 1 and 2, several event
  streams, the firmware's names including the estimator's angles), CSV and NPZ files, each damaged by one
  to three random mutations (bytes flipped, inserted, deleted or duplicated, the file truncated or
  replaced by noise; for CSV also cells set to ``nan``, ``inf``, ``1e400``, text or nothing, rows shuffled
  or repeated, header names dropped; for NPZ arrays dropped, reshaped, retyped or NaN). A case passes
  when the reader returns a log whose time increases and whose values are finite, or raises
  :class:`~quadjax.sysid.logs.LogError` naming the file; anything else, or a case slower than 5 s, fails.
* Command lines (:func:`quadjax.cli.build_parser` and :func:`quadjax.cli.check_outputs`, the checks made
  before any work): random flags of every subcommand with valid, out-of-range, non-finite and malformed
  values and output paths that are folders, under files or fine. A case passes when it parses or exits
  with status 2 and a message; a traceback fails. (Running the commands themselves is what
  ``tests/test_failures.py`` does, case by case.)

Prints the counts per outcome and the time, and exits 1 if any case failed (the first few are shown).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from quadjax.sysid import logs as L

READER_FORMATS = ("sdlog1", "sdlog2", "csv", "npz")


def _base_files(folder: Path, rng: np.random.Generator) -> dict[str, Path]:
    """One valid file per format."""
    n = 40
    t = 2.0 + np.arange(n) / 500.0
    fast = {
        **{f"pwm.m{i}_pwm": rng.integers(20000, 60000, n).astype(float) for i in range(1, 5)},
        **{f"gyro.{a}": rng.normal(0, 30, n) for a in "xyz"},
        **{f"acc.{a}": rng.normal(0, 0.1, n) + (1.0 if a == "z" else 0.0) for a in "xyz"},
        "pm.vbatMV": np.linspace(4100, 3900, n),
    }
    codes = {k: ("H" if k.startswith(("pwm", "pm")) else "f") for k in fast}
    ts = t[::4]
    slow = {
        **{f"stateEstimate.{a}": rng.normal(0, 0.1, len(ts)) for a in "xyz"},
        **{f"stateEstimate.v{a}": rng.normal(0, 0.1, len(ts)) for a in "xyz"},
        "stateEstimate.roll": rng.normal(0, 2, len(ts)),
        "stateEstimate.yaw": rng.normal(0, 2, len(ts)),
        **{f"stateEstimate.a{a}": rng.normal(0, 0.01, len(ts)) for a in "xyz"},
    }
    files = {}
    for version in (1, 2):
        path = folder / f"base{version}.bin"
        L.write_sdlog(path, [("fast", t, fast, codes), ("slow", ts, slow, {k: "f" for k in slow})], version=version)
        files[f"sdlog{version}"] = path
    header = ["time", *[f"motor.m{i}" for i in range(1, 5)], "gyro.x", "gyro.y", "gyro.z", "pos.x", "pos.y", "pos.z"]
    rows = np.column_stack([t, rng.uniform(2e4, 6e4, (n, 4)), rng.normal(0, 0.5, (n, 3)), rng.normal(0, 1, (n, 3))])
    files["csv"] = folder / "base.csv"
    np.savetxt(files["csv"], rows, delimiter=",", header=",".join(header), comments="")
    files["npz"] = folder / "base.npz"
    L.save_npz(files["npz"], L.FlightLog(time=t, commands=rows[:, 1:5], gyro=rows[:, 5:8], pos=rows[:, 8:11]))
    return files


def _mutate_bytes(raw: bytearray, rng: np.random.Generator) -> bytearray:
    kind = rng.choice(["flip", "truncate", "delete", "insert", "duplicate", "noise"])
    pos = int(rng.integers(0, max(len(raw), 1)))
    if kind == "flip" and raw:
        raw[pos] ^= int(rng.integers(1, 256))
    elif kind == "truncate":
        raw = raw[:pos]
    elif kind == "delete":
        del raw[pos : pos + int(rng.integers(1, 32))]
    elif kind == "insert":
        raw[pos:pos] = rng.integers(0, 256, int(rng.integers(1, 16))).astype(np.uint8).tobytes()
    elif kind == "duplicate":
        raw[pos:pos] = raw[pos : pos + int(rng.integers(1, 64))]
    else:
        raw = bytearray(rng.integers(0, 256, int(rng.integers(0, 400))).astype(np.uint8).tobytes())
    return raw


def _mutate_csv(text: str, rng: np.random.Generator) -> str:
    lines = text.splitlines()
    kind = rng.choice(["cell", "shuffle", "repeat", "header", "bytes", "blank"])
    if kind == "cell" and len(lines) > 1:
        k = int(rng.integers(1, len(lines)))
        cells = lines[k].split(",")
        cells[int(rng.integers(0, len(cells)))] = str(rng.choice(["nan", "inf", "-inf", "1e400", "x", "", "0x10", " "]))
        lines[k] = ",".join(cells)
    elif kind == "shuffle" and len(lines) > 2:
        body = lines[1:]
        rng.shuffle(body)
        lines = lines[:1] + body
    elif kind == "repeat" and len(lines) > 2:
        k = int(rng.integers(1, len(lines)))
        lines.insert(k, lines[k])
    elif kind == "header" and lines:
        names = lines[0].split(",")
        del names[int(rng.integers(0, len(names)))]
        lines[0] = ",".join(names)
    elif kind == "blank":
        lines = lines[: int(rng.integers(0, len(lines) + 1))]
    else:
        return _mutate_bytes(bytearray(text.encode()), rng).decode("latin-1")
    return "\n".join(lines) + "\n"


def _mutate_npz(path: Path, out: Path, rng: np.random.Generator) -> None:
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    keys = [k for k in data if k != "command_unit"]
    key = str(rng.choice(keys))
    kind = rng.choice(["drop", "reshape", "nan", "dtype", "extra", "unit"])
    if kind == "drop":
        del data[key]
    elif kind == "reshape":
        data[key] = data[key].reshape(-1)[: int(rng.integers(0, data[key].size + 1))]
    elif kind == "nan" and data[key].size:
        data[key] = data[key].astype(float)
        data[key].reshape(-1)[int(rng.integers(0, data[key].size))] = np.nan
    elif kind == "dtype":
        data[key] = data[key].astype(str)
    elif kind == "extra":
        data["surprise"] = np.zeros(3)
    else:
        data["command_unit"] = np.asarray(str(rng.choice(["pwm", "rpm", "volts", ""])))
    np.savez(out, **data)


def reader_case(base: dict[str, Path], folder: Path, rng: np.random.Generator, k: int) -> tuple[str, str]:
    """One damaged file through ``load_log``: ``(outcome, detail)`` with outcome ``ok``, ``error`` or ``FAIL``."""
    fmt = str(rng.choice(READER_FORMATS))
    src = base[fmt]
    path = folder / f"case{k % 64}{src.suffix}"
    if fmt == "npz":
        _mutate_npz(src, path, rng)
    elif fmt == "csv":
        text = src.read_text()
        for _ in range(int(rng.integers(1, 4))):
            text = _mutate_csv(text, rng)
        path.write_text(text, encoding="latin-1")
    else:
        raw = bytearray(src.read_bytes())
        for _ in range(int(rng.integers(1, 4))):
            raw = _mutate_bytes(raw, rng)
        path.write_bytes(bytes(raw))
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", L.LogWarning)
            log = L.load_log(path)
    except L.LogError as e:
        outcome = "error" if str(path) in str(e) else "FAIL"
        detail = f"{fmt}: LogError without the file name: {e}"
    except Exception as e:  # noqa: BLE001 - the point: anything else is a failure
        outcome, detail = "FAIL", f"{fmt}: {type(e).__name__}: {e}"
    else:
        fine = np.all(np.diff(log.time) > 0) and all(
            np.isfinite(getattr(log, f)).all() for f in ("time", "commands", *log.signals)
        )
        outcome, detail = ("ok", "") if fine else ("FAIL", f"{fmt}: a log with non-finite values or time")
    if time.perf_counter() - t0 > 5.0:
        outcome, detail = "FAIL", f"{fmt}: took {time.perf_counter() - t0:.1f} s"
    if outcome == "FAIL":
        kept = Path("out") / "fuzz" / f"failed{k}{src.suffix}"
        kept.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(path, kept)
        detail += f" (file kept: {kept})"
    return outcome, detail


#: Per subcommand: flag -> values to draw from (valid, out of range, non-finite, malformed).
_NUMBERS = ["1", "0", "-1", "0.5", "nan", "inf", "-inf", "1e400", "abc", "", "3,4", "1e-12"]
_TRIPLES = ["0,0,1", "1,2", "nan,0,1", "inf,0,0", "a,b,c", "1,2,3,4", "", "0,0,1e300"]
CLI_FLAGS = {
    "simulate": {
        "--num": _NUMBERS,
        "--duration": _NUMBERS,
        "--dt": _NUMBERS,
        "--spread": _NUMBERS,
        "--tilt": _NUMBERS + ["89", "90"],
        "--param-spread": _NUMBERS + ["0.99", "5"],
        "--devices": _NUMBERS,
        "--record-every": _NUMBERS,
        "--tolerance": _NUMBERS,
        "--controller-setpoint": _TRIPLES,
        "--preset": ["crazyflie21", "nope", ""],
        "--integrator": ["rk4", "euler", "rk45"],
        "--formulation": ["quaternion", "euler", "nope"],
        "--layout": ["x", "plus", "hexa", "q"],
    },
    "identify": {
        "--mass": _NUMBERS,
        "--window": _NUMBERS,
        "--preroll": _NUMBERS + ["10", "11"],
        "--dt": _NUMBERS,
        "--optax-steps": _NUMBERS,
        "--max-iterations": _NUMBERS,
        "--validation-every": _NUMBERS,
        "--motor-unit": ["pwm", "rpm", "volts"],
        "--preset": ["crazyflie21", "nope"],
    },
    "evaluate": {"--mass": _NUMBERS, "--horizon": _NUMBERS, "--preroll": _NUMBERS},
    "design": {
        "--duration": _NUMBERS,
        "--rate": _NUMBERS,
        "--box": _TRIPLES,
        "--centre": _TRIPLES,
        "--steps": _NUMBERS,
        "--tilt": _NUMBERS,
    },
    "diagnose": {"--mass": _NUMBERS, "--threshold": _NUMBERS, "--arm-length": _NUMBERS},
    "optimize": {
        "--iterations": _NUMBERS,
        "--duration": _NUMBERS,
        "--goal": _TRIPLES,
        "--tolerance": _NUMBERS,
        "--task": ["goto", "flip", "waypoints", "loop"],
        "--solver": ["ilqr", "shooting", "multiple_shooting", "newton"],
    },
}
_POSITIONAL = {
    "identify": ["log.bin"],
    "evaluate": ["log.bin", "--params", "crazyflie21"],
    "design": [],
    "diagnose": ["log.bin", "--reference", "ref.bin"],
}


def cli_case(parser_factory, check_outputs, folder: Path, rng: np.random.Generator) -> tuple[str, str]:
    """One random command line through the parser and the output checks."""
    command = str(rng.choice(sorted(CLI_FLAGS)))
    argv = [command, *_POSITIONAL.get(command, [])]
    flags = CLI_FLAGS[command]
    for flag in rng.choice(sorted(flags), size=int(rng.integers(0, 4)), replace=False):
        argv += [str(flag), str(rng.choice(flags[flag]))]
    if command in ("identify", "evaluate", "diagnose") and "--mass" not in argv:
        argv += ["--mass", "0.03"]
    outputs = {"simulate": ["--out", "--plot"], "design": ["--out", "--json", "--plot"]}.get(
        command, ["--json", "--plot"]
    )
    if rng.random() < 0.5:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "a_file").write_text("x")
        target = rng.choice([folder / "ok" / "r.out", folder, folder / "a_file" / "r.out"])
        argv += [str(rng.choice(outputs)), str(target)]
    parser = parser_factory()
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            args = parser.parse_args(argv)
            check_outputs(parser, args)
    except SystemExit as e:
        if e.code == 2 and err.getvalue().strip():
            return "error", ""
        return "FAIL", f"{argv}: exit {e.code} with stderr {err.getvalue()!r}"
    except Exception as e:  # noqa: BLE001
        return "FAIL", f"{argv}: {type(e).__name__}: {e}"
    return "ok", ""


def run(cases: int, cli: int, seed: int = 0) -> dict:
    """Run ``cases`` reader cases and ``cli`` command lines; counts per outcome, failures and times."""
    from quadjax.cli import build_parser, check_outputs

    rng = np.random.default_rng(seed)
    counts = {"reader": {"ok": 0, "error": 0, "FAIL": 0}, "cli": {"ok": 0, "error": 0, "FAIL": 0}}
    failures: list[str] = []
    times = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        base = _base_files(folder, rng)
        t0 = time.perf_counter()
        for k in range(cases):
            outcome, detail = reader_case(base, folder, rng, k)
            counts["reader"][outcome] += 1
            if detail and outcome == "FAIL":
                failures.append(detail)
        times["reader_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(cli):
            outcome, detail = cli_case(build_parser, check_outputs, folder / "cli", rng)
            counts["cli"][outcome] += 1
            if outcome == "FAIL":
                failures.append(detail)
        times["cli_s"] = time.perf_counter() - t0
    return {"counts": counts, "failures": failures, **times}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, default=10_000, help="reader cases (default: %(default)s)")
    ap.add_argument("--cli", type=int, default=2_000, help="command lines (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    res = run(args.cases, args.cli, args.seed)
    for part in ("reader", "cli"):
        c = res["counts"][part]
        n = sum(c.values())
        print(
            f"{part:7s} {n:6d} cases in {res[part + '_s']:7.1f} s: {c['ok']} ok, {c['error']} clear errors, "
            f"{c['FAIL']} failures"
        )
    for line in res["failures"][:10]:
        print("FAIL", line)
    return 1 if res["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
