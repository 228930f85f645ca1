"""Environment steps per second through brax's training wrappers, compile time apart.

Workload: ``quadjax_hover`` (Crazyflie 2.1, default domain randomisation,
float32, RK4, 4 physics substeps per 50 Hz control step), wrapped exactly as
brax PPO wraps it (``VmapWrapper`` + ``EpisodeWrapper(200)`` +
``AutoResetWrapper``; ``--wrapper fresh``: ``quadjax.envs.wrap_for_training``), ``--steps`` control steps per call under ``lax.scan``
with a held per-environment action near hover. Also reports the PPO
example's wall time and evaluation (``examples/train_hover_ppo.py``), read
from its ``evaluation.json`` (``--train`` runs it first).

Needs the ``rl`` extra (``make bench-rl`` uses ``.venv-rl``).

    python benchmarks/env_throughput.py [--n 256 4096 65536] [--actions rotor ctbr] [--devices 2] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

from _common import add_xla_arguments, apply_xla_arguments, compile_and_time, write_json

ROOT = Path(__file__).resolve().parents[1]


def bench(n: int, action: str, steps: int, repeats: int, wrapper: str = "brax") -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np
    from brax.envs.wrappers import training as wrappers

    import quadjax as qj
    from quadjax import envs as qenvs

    wrap = wrappers.wrap if wrapper == "brax" else qenvs.wrap_for_training
    env = wrap(qenvs.Hover(action=action), episode_length=200)
    devices = len(jax.devices())
    if devices > 1 and n % devices == 0:
        env = qenvs.MeshWrapper(env, qj.vehicle_mesh())
    else:
        devices = 1
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), n))
    actions = 0.05 * jax.random.uniform(jax.random.PRNGKey(1), (n, 4), jnp.float32, -1.0, 1.0)

    def run(state, actions):
        def body(s, _):
            s = env.step(s, actions)
            return s, s.reward.mean()

        return jax.lax.scan(body, state, None, length=steps)

    t = compile_and_time(run, (state, actions), repeats)
    final, rewards = t["out"]
    assert np.isfinite(np.asarray(final.obs)).all(), "environment produced NaN"
    sps = n * steps / t["run_s"]
    return {
        "action": action,
        "wrapper": wrapper,
        "n": n,
        "steps": steps,
        "devices": devices,
        "env_steps_per_s": sps,
        "physics_steps_per_s": sps * env.unwrapped.substeps,
        "compile_s": t["compile_s"],
    }


def ppo_record(path: Path) -> dict | None:
    if not path.is_file():
        return None
    r = json.loads(path.read_text())
    return {
        k: r[k]
        for k in (
            "task",
            "timesteps",
            "train_seconds",
            "steps_per_second",
            "success_rate",
            "crashed",
            "max_error_in_window_m",
            "episodes",
            "seed",
        )
    } | {"compile_seconds": r.get("compile_seconds")}  # absent from files written before it was measured


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[256, 4096, 65536])
    ap.add_argument("--actions", nargs="+", default=["rotor", "ctbr"], choices=["rotor", "ctbr"])
    ap.add_argument(
        "--wrapper",
        choices=["brax", "fresh"],
        default="brax",
        help="brax.envs.training.wrap, or quadjax.envs.wrap_for_training (fresh resets)",
    )
    ap.add_argument("--steps", type=int, default=200, help="control steps per timed call (default: %(default)s)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument(
        "--ppo",
        type=Path,
        default=ROOT / "out" / "ppo" / "evaluation.json",
        help="the PPO example's evaluation.json (default: %(default)s)",
    )
    ap.add_argument("--train", action="store_true", help="run examples/train_hover_ppo.py first (about 2 minutes)")
    ap.add_argument("--json", help="write the records here")
    add_xla_arguments(ap)
    args = ap.parse_args(argv)
    apply_xla_arguments(args)
    import jax

    print(
        f"jax {jax.__version__} on {jax.devices()[0].platform} ({platform.processor() or platform.machine()}), "
        f"{len(jax.devices())} device(s)"
    )
    print(f"{'action':>6} {'N':>7} {'devices':>7} {'env steps/s':>13} {'physics steps/s':>16} {'compile s':>10}")
    records = []
    for action in args.actions:
        for n in args.n:
            r = bench(n, action, args.steps, args.repeats, args.wrapper)
            records.append(r)
            print(
                f"{action:>6} {n:>7} {r['devices']:>7} {r['env_steps_per_s']:>13.3e} "
                f"{r['physics_steps_per_s']:>16.3e} {r['compile_s']:>10.2f}",
                flush=True,
            )
    if args.train:
        sys.path.insert(0, str(ROOT / "examples"))
        import train_hover_ppo

        train_hover_ppo.main(["--out", str(args.ppo.parent)])
    ppo = ppo_record(args.ppo)
    if ppo:
        print(
            f"\nPPO example ({args.ppo}): {ppo['timesteps']:,d} steps in {ppo['train_seconds']:.1f} s of training "
            f"(compiling apart: {ppo['compile_seconds'] if ppo['compile_seconds'] is not None else 'not recorded'} s; "
            f"{ppo['steps_per_second']:,d} env steps/s incl. the updates), success {100 * ppo['success_rate']:.1f} % "
            f"of {ppo['episodes']} episodes, max error in the hold window p95 {100 * ppo['max_error_in_window_m']['p95']:.1f} cm"
        )
    else:
        print(f"\n(no PPO result at {args.ppo}; run with --train or `make train-hover`)")
    write_json(args.json, {"env": records, "ppo": ppo})
    return records


if __name__ == "__main__":
    main()
