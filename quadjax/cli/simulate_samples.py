"""``quadjax simulate --params ID.json [--samples N] [--commands SOLUTION.json]``: an identified vehicle, the sets
drawn from its estimate, and an ``optimize`` solution flown open loop on all of them.

With ``--samples`` the fleet is the identified vehicle (vehicle 0, what the identification says it is) and
``N`` sets drawn from its estimate and covariance (:func:`quadjax.sysid.sampling.parameter_samples`), every
one starting from the same state, so the spread of where they end is the identification's uncertainty
carried through the flight: distance from where the identified vehicle ends (p50, p95, max), the largest
tilt, and how many crash.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["add_arguments", "fleet", "load_solution", "nominal_vehicle", "report", "solution_runner"]

#: Degrees: a vehicle tilted further than this at any time has crashed (it is upside down).
CRASH_TILT = 90.0


def add_arguments(sim: argparse.ArgumentParser) -> None:
    from quadjax.cli.arguments import positive

    sim.add_argument(
        "--params",
        type=Path,
        metavar="ID.json",
        help="the vehicle of a quadjax identify --json file in place of --preset (its mass included)",
    )
    sim.add_argument(
        "--samples",
        type=positive(int),
        metavar="N",
        help="with --params: fly the identified vehicle and N sets drawn from its estimate and covariance "
        "(robust errors, correlations kept, unphysical draws redrawn), all from one start, and report where "
        "they end against it; replaces --num and --param-spread",
    )
    sim.add_argument(
        "--commands",
        type=Path,
        metavar="SOLUTION.json",
        help="fly the commands of a quadjax optimize --json solution open loop from its first state (its dt "
        "and length replace --dt and --duration)",
    )


def nominal_vehicle(args: argparse.Namespace, qj: Any, dtype: Any) -> Any:
    """The preset, or the vehicle of ``--params``."""
    if args.params is None:
        return qj.preset(args.preset, dtype=dtype)
    from quadjax.sysid.param_sets import params_from_json

    try:
        data = json.loads(Path(args.params).read_text())
        return params_from_json(data, source=str(args.params), dtype=dtype)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, ValueError) as e:
        raise SystemExit(f"quadjax simulate: --params {args.params}: {e}") from None


def load_solution(args: argparse.Namespace) -> dict:
    """``--commands``: the solution's commands (T, n), dt and first state; sets ``args.dt``, ``args.duration``
    and ``args.record_every`` to fly all of it, recording every step."""
    path = Path(args.commands)
    try:
        data = json.loads(path.read_text())
        u = np.asarray(data["commands"], float)
        x0 = np.asarray(data["states"][0], float)
        dt = float(data["dt"])
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError, IndexError) as e:
        raise SystemExit(
            f"quadjax simulate: --commands {path}: not a quadjax optimize --json solution (commands, states, dt): {e}"
        ) from None
    if u.ndim != 2 or u.shape[0] < 1 or x0.shape != (17,) or not (math.isfinite(dt) and dt > 0):
        raise SystemExit(
            f"quadjax simulate: --commands {path}: commands of shape {u.shape}, a first state of shape {x0.shape} "
            f"and dt = {dt!r}: expected (T, n) commands, a 17-value state (pos vel quat omega rotor) and dt > 0"
        )
    if not (np.isfinite(u).all() and np.isfinite(x0).all()):
        raise SystemExit(f"quadjax simulate: --commands {path}: the commands or the first state are not finite")
    args.dt, args.duration, args.record_every = dt, dt * u.shape[0], 1
    print(f"  --commands {path}: {u.shape[0]} steps of {dt:g} s, flown open loop from its first state")
    return {"commands": u, "state": x0, "dt": dt}


def fleet(args: argparse.Namespace, qj: Any, model: Any, nominal: Any, state: Any, dtype: Any) -> tuple:
    """``--samples``: (params, states) of the identified vehicle followed by the drawn sets, all in ``state``."""
    import jax
    import jax.numpy as jnp

    from quadjax.sysid.sampling import parameter_samples

    try:
        draw = parameter_samples(args.params, args.samples, seed=args.seed, dtype=dtype)
    except ValueError as e:
        raise SystemExit(f"quadjax simulate: --samples: {e}") from None
    params = jax.tree_util.tree_map(
        lambda a, b: jnp.concatenate([jnp.asarray(a, b.dtype)[None], b]), nominal, draw.params
    )
    states = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (args.samples + 1,) + a.shape), state)
    left = f"; not drawn: {', '.join(draw.left_out)}" if draw.left_out else ""
    print(
        f"  --samples {args.samples} from {args.params}: {', '.join(draw.names)} "
        f"({'robust' if draw.robust else 'plain'} errors, {100 * draw.accepted:.1f} % of draws physical){left}"
    )
    return params, states


def solution_runner(qj: Any, model: Any, solution: dict, dtype: Any):
    """Every vehicle flies the solution's commands open loop: (params, states) -> (trajectories, commands)."""
    import jax
    import jax.numpy as jnp

    u = jnp.asarray(solution["commands"], dtype)

    def run(params, states):
        def one(p, s):
            return qj.rollout(model, p, s, u, solution["dt"]), u

        return jax.vmap(one)(params, states)

    return run


def solution_state(qj: Any, model: Any, nominal: Any, solution: dict, dtype: Any) -> Any:
    """The solution's first state in ``model``'s formulation."""
    x = solution["state"]
    return qj.initial_state(
        model, nominal, pos=x[0:3], vel=x[3:6], quat=x[6:10], omega=x[10:13], rotor=x[13:17], dtype=dtype
    )


def report(args: argparse.Namespace, traj: Any, setpoint: np.ndarray) -> dict:
    """Print and return where the drawn sets end against the identified vehicle (vehicle 0)."""
    from quadjax.sysid.sampling import dispersion_summary

    pos, quat = np.asarray(traj.pos), np.asarray(traj.quat)  # (n, T, 3), (n, T, 4)
    tilt = np.degrees(np.arccos(np.clip(1.0 - 2.0 * (quat[..., 1] ** 2 + quat[..., 2] ** 2), -1.0, 1.0)))
    finite = np.isfinite(pos).all(axis=(1, 2)) & np.isfinite(quat).all(axis=(1, 2))
    worst = np.where(finite, np.nanmax(np.where(np.isfinite(tilt), tilt, 180.0), axis=1), 180.0)
    below = np.nanmin(np.where(np.isfinite(pos[..., 2]), pos[..., 2], -np.inf), axis=1) < -0.01
    crashed = ~finite | (worst > CRASH_TILT) | below
    if crashed[0]:
        print("  note: the identified vehicle itself crashes on this flight; distances are from where it ends")
    s = dispersion_summary(pos[1:, -1], pos[0, -1], worst[1:], crashed[1:])
    d, t = s["distance_m"], s["tilt_deg"]
    print(
        f"  {s['num']} drawn sets against the identified vehicle (which ends at "
        f"{', '.join(f'{v:.3f}' for v in pos[0, -1])} m): final position off by p50 {d['p50']:.4f}, "
        f"p95 {d['p95']:.4f}, max {d['max']:.4f} m (std {', '.join(f'{v:.4f}' for v in s['std_m'])} m); "
        f"largest tilt p50 {t['p50']:.1f}, p95 {t['p95']:.1f}, max {t['max']:.1f} deg; crashed "
        f"{s['crashed']} of {s['num']} (below the ground, past {CRASH_TILT:g} deg, or not finite)"
    )
    s["nominal_final_m"] = pos[0, -1].tolist()
    s["setpoint_m"] = np.asarray(setpoint).tolist()
    if getattr(args, "json", None):
        Path(args.json).write_text(json.dumps(s, indent=1))
        print(f"  wrote {args.json}")
    return s
