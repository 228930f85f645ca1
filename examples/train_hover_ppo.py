"""Train a hover policy with brax PPO on the CPU, then evaluate it on 1000 episodes.

    python examples/train_hover_ppo.py --out out/ppo        # (needs the rl extra: make train-hover)
    python examples/train_hover_ppo.py --task figure8 --out out/ppo-figure8

The task (``quadjax_hover``): start within 0.5 m and 30° of the target, at
rest, with randomised mass, thrust and moment coefficients, inertia and motor
lag (:data:`quadjax.envs.DEFAULT_RANDOMIZATION`); success is staying within
5 cm of the target for the whole of seconds 2 to 3 of the episode, without
crashing. The same settings train the other two envs (``--task reach``:
within 5 cm of a target up to 1 m away for seconds 2 to 3; ``--task
figure8``: within 10 cm of the moving reference for seconds 1 to 8, a whole
loop; ``--task takeoff``: from rest on the ground, motors idle, within 5 cm of a
point 1 m up for seconds 2 to 3; trained with half the episodes starting in the air, see
:class:`quadjax.envs.TakeOff`; ``--task land``: from hover 1 m up, touch down slower than 0.5 m/s
and be on the ground within 2 cm of the pad for seconds 2 to 3). Writes ``reward_curve.png``, ``policy.params`` (brax's
``model.save_params`` format), ``evaluation.json`` and prints the evaluation.
Everything follows from ``--seed``: the same seed on the same machine gives
the same policy. ``--evaluate out/ppo/policy.params`` loads a saved policy and
evaluates it again, optionally under wind (``--wind N``) or observation noise
(``--obs-noise m``) that it never saw in training.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from brax.io import model as brax_model
from brax.training.agents.ppo import networks as ppo_networks
from brax.training.agents.ppo import train as ppo

from quadjax import envs as qenvs
from quadjax.envs.export import export_policy_c

#: PPO settings used by the example (brax's ``ppo.train`` keywords).
PPO_CONFIG = dict(
    num_timesteps=12_000_000,
    episode_length=200,
    num_envs=1024,
    batch_size=512,
    num_minibatches=16,
    unroll_length=16,
    num_updates_per_batch=4,
    discounting=0.97,
    gae_lambda=0.95,
    learning_rate=1e-3,
    entropy_cost=3e-3,
    clipping_epsilon=0.2,
    normalize_observations=True,
    reward_scaling=1.0,
    max_grad_norm=1.0,
    num_evals=11,
    num_eval_envs=256,
    wrap_env_fn=qenvs.wrap_for_training,  # fresh parameters and start for every episode
)
HIDDEN = dict(policy_hidden_layer_sizes=(64, 64), value_hidden_layer_sizes=(128, 128))
#: Per task: env class, evaluation length (50 Hz steps), first step of the hold window, tolerance (m).
TASKS = {
    "hover": dict(env=qenvs.Hover, steps=150, hold_from=100, tolerance=0.05),
    "reach": dict(env=qenvs.Reach, steps=150, hold_from=100, tolerance=0.05),
    "figure8": dict(env=qenvs.Figure8, steps=400, hold_from=50, tolerance=0.10),
    # Trained with half the episodes starting in the air (TakeOff's curriculum), evaluated from the ground only.
    "takeoff": dict(env=qenvs.TakeOff, steps=150, hold_from=100, tolerance=0.05, train=dict(air_starts=0.5)),
    # Landed: within 2 cm of the pad (on the ground) for seconds 2 to 3, no hard touchdown, on the plane at the end.
    "land": dict(env=qenvs.Land, steps=150, hold_from=100, tolerance=0.02, landed=True),
}


def make_env(task: str = "hover", **kwargs):
    return TASKS[task]["env"](**kwargs)


def train(seed: int = 0, env_kwargs: dict | None = None, progress=None, task: str = "hover", **overrides):
    """Run brax PPO on the task's env; returns ``(make_policy, params, curve, seconds)``."""
    env = make_env(task, **{**TASKS[task].get("train", {}), **(env_kwargs or {})})
    config = dict(PPO_CONFIG, **overrides)
    curve = []

    def on_progress(step, metrics):
        curve.append((int(step), float(metrics["eval/episode_reward"])))
        if progress:
            progress(step, metrics)

    t0 = time.perf_counter()
    make_policy, params, _ = ppo.train(
        environment=env,
        seed=seed,
        network_factory=functools.partial(ppo_networks.make_ppo_networks, **HIDDEN),
        progress_fn=on_progress,
        **config,
    )
    return make_policy, params, curve, time.perf_counter() - t0


def evaluate(
    make_policy, params, num_episodes: int = 1000, seed: int = 123, env_kwargs: dict | None = None, task: str = "hover"
) -> dict:
    """Fly the deterministic policy from ``num_episodes`` random starts; success statistics."""
    env = make_env(task, **(env_kwargs or {}))
    spec = TASKS[task]
    policy = make_policy(params, deterministic=True)
    reset, step = jax.vmap(env.reset), jax.vmap(env.step)

    @jax.jit
    def run(key):
        state = reset(jax.random.split(key, num_episodes))

        def body(carry, k):
            s, alive = carry
            a, _ = jax.vmap(policy)(s.obs, jax.random.split(k, num_episodes))
            s = step(s, a)
            alive = alive & (s.done == 0)
            return (s, alive), (s.metrics["distance"], alive, s.pipeline_state.vehicle.pos[:, 2])

        alive0 = jnp.ones(num_episodes, bool)
        _, (dist, alive, z) = jax.lax.scan(body, (state, alive0), jax.random.split(key, spec["steps"]))
        start = state.metrics["distance"]
        return dist, alive, start, z

    dist, alive, start, z = map(np.asarray, run(jax.random.PRNGKey(seed)))
    hold = dist[spec["hold_from"] :]
    ok = alive[-1] & (hold.max(axis=0) <= spec["tolerance"])
    extra = {}
    if spec.get("landed"):  # on the plane (in contact) at the end, not hovering just above the pad
        on_ground = z[-1] <= env.model.ground.height
        ok = ok & on_ground
        extra["on_ground_at_end"] = int(on_ground.sum())
    return {
        "task": task,
        "tolerance_m": spec["tolerance"],
        "hold_window_s": [spec["hold_from"] * env.control_dt, spec["steps"] * env.control_dt],
        "episodes": num_episodes,
        "success_rate": float(ok.mean()),
        "crashed": int((~alive[-1]).sum()),
        "max_error_in_window_m": {
            "median": float(np.median(hold.max(0))),
            "p95": float(np.percentile(hold.max(0), 95)),
        },
        "rms_error_in_window_m": float(np.sqrt(np.mean(hold**2))),
        "final_error_m": {"median": float(np.median(dist[-1])), "p95": float(np.percentile(dist[-1], 95))},
        "start_distance_m": {"max": float(start.max())},
        **extra,
    }


def load_policy(path: Path, task: str = "hover", action: str = "rotor"):
    """``(make_policy, params)`` from a ``policy.params`` this script saved (same network sizes)."""
    from brax.training.acme import running_statistics

    env = make_env(task, action=action)
    networks = ppo_networks.make_ppo_networks(
        env.observation_size, env.action_size, preprocess_observations_fn=running_statistics.normalize, **HIDDEN
    )
    return ppo_networks.make_inference_fn(networks), brax_model.load_params(str(path))


def _report(result: dict) -> str:
    t0, t1 = result["hold_window_s"]
    return (
        f"evaluation on {result['episodes']} episodes: success {100 * result['success_rate']:.1f} % "
        f"(within {100 * result['tolerance_m']:.0f} cm from {t0:g} s to {t1:g} s), crashed {result['crashed']}, "
        f"max error in that window: median {100 * result['max_error_in_window_m']['median']:.1f} cm, "
        f"p95 {100 * result['max_error_in_window_m']['p95']:.1f} cm, RMS {100 * result['rms_error_in_window_m']:.1f} cm"
    )


def plot_curve(curve, path: Path, title: str = "brax PPO on quadjax_hover") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps, reward = zip(*curve)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(np.asarray(steps) / 1e6, reward, marker="o")
    ax.set_xlabel("environment steps (millions)")
    ax.set_ylabel("evaluation episode reward")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/ppo"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--task", choices=sorted(TASKS), default="hover")
    ap.add_argument(
        "--action",
        choices=list(qenvs.ACTIONS),
        default="rotor",
        help="rotor commands, or collective thrust + body rates (default: %(default)s)",
    )
    ap.add_argument("--timesteps", type=int, default=PPO_CONFIG["num_timesteps"])
    ap.add_argument("--episodes", type=int, default=1000, help="evaluation episodes")
    ap.add_argument(
        "--evals", type=int, default=PPO_CONFIG["num_evals"], help="evaluations during training (reward curve points)"
    )
    ap.add_argument(
        "--evaluate",
        type=Path,
        metavar="POLICY",
        help="no training: evaluate a saved policy.params (of this --task and --action)",
    )
    ap.add_argument(
        "--export",
        type=Path,
        metavar="POLICY.c",
        help="also write the policy as a standalone C file (weights, MLP, normalisation, action mapping; "
        "docs/rl.md: onto a Crazyflie)",
    )
    ap.add_argument("--wind", type=float, default=0.0, help="evaluate with a constant wind force up to this many N")
    ap.add_argument(
        "--obs-noise",
        type=float,
        default=0.0,
        help="evaluate with observation noise of this standard deviation on position (m); "
        "10x it on velocity (m/s) and body rates (rad/s), 4x on the rotation-matrix entries",
    )
    args = ap.parse_args(argv)
    eval_kwargs = dict(action=args.action)
    if args.wind or args.obs_noise:
        n = args.obs_noise
        eval_kwargs.update(
            randomization=dataclasses.replace(qenvs.DEFAULT_RANDOMIZATION, wind=args.wind),
            obs_noise=qenvs.ObservationNoise(pos=n, vel=10 * n, rot=4 * n, omega=10 * n),
        )
    if args.evaluate:
        make_policy, params = load_policy(args.evaluate, args.task, args.action)
        if args.export:
            print(f"wrote {export_policy_c(args.export, params, make_env(args.task, action=args.action))}")
        result = evaluate(make_policy, params, args.episodes, env_kwargs=eval_kwargs, task=args.task)
        result.update(policy=str(args.evaluate), wind=args.wind, obs_noise=args.obs_noise)
        print(
            _report(result)
            + (
                f" (wind up to {args.wind} N, observation noise {args.obs_noise} m)"
                if args.wind or args.obs_noise
                else ""
            )
        )
        return result
    args.out.mkdir(parents=True, exist_ok=True)

    def progress(step, metrics):
        print(f"  {step:>10,d} steps   eval reward {float(metrics['eval/episode_reward']):8.2f}", flush=True)

    print(
        f"training brax PPO on quadjax_{args.task} ({args.action} actions), {args.timesteps:,d} steps, seed {args.seed}"
    )
    env_kwargs = dict(action=args.action)
    make_policy, params, curve, seconds = train(
        args.seed, env_kwargs, progress=progress, task=args.task, num_timesteps=args.timesteps, num_evals=args.evals
    )
    result = evaluate(make_policy, params, args.episodes, env_kwargs=eval_kwargs, task=args.task)
    result.update(
        action=args.action,
        train_seconds=round(seconds, 1),
        timesteps=args.timesteps,
        seed=args.seed,
        steps_per_second=round(curve[-1][0] / seconds),
        reward_curve=curve,
    )
    brax_model.save_params(str(args.out / "policy.params"), params)
    if args.export:
        print(f"wrote {export_policy_c(args.export, params, make_env(args.task, action=args.action))}")
    plot_curve(curve, args.out / "reward_curve.png", f"brax PPO on quadjax_{args.task}")
    (args.out / "evaluation.json").write_text(json.dumps(result, indent=2))
    print(f"trained in {seconds:.0f} s ({result['steps_per_second']:,d} env steps/s incl. training)")
    print(_report(result))
    print(f"wrote {args.out}/reward_curve.png, policy.params, evaluation.json")
    return result


if __name__ == "__main__":
    main()
