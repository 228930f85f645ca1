"""Train a hover policy with brax PPO on the CPU in about 20 s, then evaluate it on 1000 episodes.

    python examples/train_hover_ppo.py --out out/ppo        # (needs the rl extra: make train-hover)
    python examples/train_hover_ppo.py --task figure8 --out out/ppo-figure8

The task (``quadjax_hover``): start within 0.5 m and 30° of the target, at
rest, with randomised mass, thrust and moment coefficients, inertia and motor
lag (:data:`quadjax.envs.DEFAULT_RANDOMIZATION`); success is staying within
5 cm of the target for the whole of seconds 2 to 3 of the episode, without
crashing. The same settings (:data:`PPO_CONFIG`, :data:`NETWORK`: 2 M steps)
train ``--task reach`` (within 5 cm of a target up to 1 m away for seconds 2
to 3) and ``--task figure8`` (within 10 cm of the moving reference for seconds
1 to 8, a whole loop). ``--task takeoff`` (from rest on the ground, motors
idle, within 5 cm of a point 1 m up for seconds 2 to 3; trained with half the
episodes starting in the air, see :class:`quadjax.envs.TakeOff`) and ``--task
land`` (from hover 1 m up, touch down slower than 0.5 m/s and be on the ground
within 2 cm of the pad for seconds 2 to 3) train with the earlier, longer
settings (:data:`PPO_CONFIG_LONG`, 12 M steps).

Run as a script, the CPU is split into ``--cpu-devices`` XLA devices (default
2) and brax's PPO runs data-parallel over them. The training time printed and
written (``train_seconds``) leaves out JAX's compilation (``compile_seconds``,
measured by :class:`quadjax.timing.CompileClock`) and the evaluations of the
training curve. Writes ``training_curve.png`` (success on the evaluation
against training seconds), ``policy.params`` (brax's ``model.save_params``
format), ``evaluation.json`` and prints the evaluation. Everything follows from
``--seed``: the same seed on the same machine gives the same policy.
``--evaluate out/ppo/policy.params`` loads a saved policy and evaluates it
again, optionally under wind (``--wind N``) or observation noise
(``--obs-noise m``) that it never saw in training.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import sys
import time
from pathlib import Path

#: ``--cpu-devices`` by default: 2, or 1 on one core.
CPU_DEVICES = min(2, os.cpu_count() or 1)


def _split_cpu(argv) -> None:
    """Before JAX starts: the CPU as ``--cpu-devices`` XLA devices (default :data:`CPU_DEVICES`), over
    which brax's PPO runs data-parallel (its pmap); an ``XLA_FLAGS`` that already sets a count wins."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--cpu-devices", type=int, default=CPU_DEVICES)
    n = pre.parse_known_args(argv)[0].cpu_devices
    flags = os.environ.get("XLA_FLAGS", "")
    if n > 1 and "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


if __name__ == "__main__":
    _split_cpu(sys.argv[1:])

import jax
import jax.numpy as jnp
import numpy as np
from brax.io import model as brax_model
from brax.training.agents.ppo import networks as ppo_networks
from brax.training.agents.ppo import train as ppo

from quadjax import envs as qenvs
from quadjax.envs.export import export_policy_c
from quadjax.timing import CompileClock

#: PPO settings used by the example (brax's ``ppo.train`` keywords) for hover, reach and figure-8: 2 M
#: environment steps in small batches (512 environments, 16 gradient steps per 32 768 steps) at a high
#: learning rate; docs/rl.md has the settings tried and their success against training seconds.
PPO_CONFIG = dict(
    num_timesteps=2_000_000,
    episode_length=200,
    num_envs=512,
    batch_size=256,
    num_minibatches=8,
    unroll_length=16,
    num_updates_per_batch=2,
    discounting=0.97,
    gae_lambda=0.95,
    learning_rate=5e-3,
    entropy_cost=1e-3,
    clipping_epsilon=0.2,
    normalize_observations=True,
    reward_scaling=1.0,
    max_grad_norm=1.0,
    num_evals=9,
    run_evals=False,  # the example's own success evaluation (1000 episodes, time left out) replaces brax's
    wrap_env_fn=qenvs.wrap_for_training,  # fresh parameters and start for every episode
)
#: The networks: a Gaussian policy (brax's ``"normal"`` head, no tanh: the env clips actions to [-1, 1])
#: whose exploration noise starts at a standard deviation of 0.2 -- brax's default tanh-normal head
#: starts at 0.69 in the pre-tanh space, which tumbles the vehicle (0 % success for the first 2 M steps
#: of the earlier settings, docs/rl.md).
NETWORK = dict(
    policy_hidden_layer_sizes=(64, 64),
    value_hidden_layer_sizes=(64, 64),
    distribution_type="normal",
    noise_std_type="log",
    init_noise_std=0.2,
)
#: The earlier, slower settings (12 M steps, 1024 environments, tanh-normal head): what take-off and landing
#: are trained with (100 % on both; the fast settings at 3.1 M steps gave take-off 96.2 % with seed 0 but
#: 0.0 % with seed 1, and landing 0.0 %: docs/rl.md).
PPO_CONFIG_LONG = dict(
    PPO_CONFIG,
    num_timesteps=12_000_000,
    num_envs=1024,
    batch_size=512,
    num_minibatches=16,
    num_updates_per_batch=4,
    learning_rate=1e-3,
    entropy_cost=3e-3,
    num_evals=11,
)
NETWORK_LONG = dict(policy_hidden_layer_sizes=(64, 64), value_hidden_layer_sizes=(128, 128))
#: Reach and figure-8: the same settings for 3.1 M steps (at 2 M neither is there yet; docs/rl.md has their curves).
PPO_CONFIG_3M = dict(PPO_CONFIG, num_timesteps=3_100_000, num_evals=7)
#: Per task: env class, evaluation length (50 Hz steps), first step of the hold window, tolerance (m).
TASKS = {
    "hover": dict(env=qenvs.Hover, steps=150, hold_from=100, tolerance=0.05),
    "reach": dict(env=qenvs.Reach, steps=150, hold_from=100, tolerance=0.05, ppo=PPO_CONFIG_3M),
    "figure8": dict(env=qenvs.Figure8, steps=400, hold_from=50, tolerance=0.10, ppo=PPO_CONFIG_3M),
    # Trained with half the episodes starting in the air (TakeOff's curriculum), evaluated from the ground only.
    "takeoff": dict(
        env=qenvs.TakeOff,
        steps=150,
        hold_from=100,
        tolerance=0.05,
        train=dict(air_starts=0.5),
        ppo=PPO_CONFIG_LONG,
        network=NETWORK_LONG,
    ),
    # Landed: within 2 cm of the pad (on the ground) for seconds 2 to 3, no hard touchdown, on the plane at the end.
    "land": dict(
        env=qenvs.Land, steps=150, hold_from=100, tolerance=0.02, landed=True, ppo=PPO_CONFIG_LONG, network=NETWORK_LONG
    ),
}


def make_env(task: str = "hover", **kwargs):
    return TASKS[task]["env"](**kwargs)


def settings(task: str = "hover") -> tuple[dict, dict]:
    """``(PPO keywords, network keywords)`` the example trains ``task`` with."""
    spec = TASKS[task]
    return dict(spec.get("ppo", PPO_CONFIG)), dict(spec.get("network", NETWORK))


def train(
    seed: int = 0,
    env_kwargs: dict | None = None,
    progress=None,
    task: str = "hover",
    curve_episodes: int = 1000,
    evaluator: "Evaluator | None" = None,
    **overrides,
):
    """Run brax PPO on the task's env; returns ``(make_policy, params, curve, seconds)``.

    ``curve``: at every one of brax's ``num_evals`` points, ``{"step", "train_s", "success"}``, the
    success rate of :func:`evaluate` on ``curve_episodes`` episodes (0: none; ``evaluator``: this
    :class:`Evaluator` instead) after ``train_s`` seconds of training. ``seconds``: ``{"train_s", "compile_s", "evaluation_s", "wall_s"}`` of the
    training call, split by :class:`quadjax.timing.CompileClock`: compiling (JAX's trace, lowering and
    backend compile spans) and the curve's evaluations are left out of ``train_s``.
    """
    env = make_env(task, **{**TASKS[task].get("train", {}), **(env_kwargs or {})})
    config, network = settings(task)
    config.update(overrides)
    curve = []
    clock = CompileClock()
    if evaluator is None and curve_episodes:
        evaluator = Evaluator(task, curve_episodes, env_kwargs=env_kwargs)  # the training env, without its curriculum

    def on_params(step, make_policy, params):
        at = time.time()
        point = {"step": int(step), "train_s": round(clock.split(at)["run_s"], 2)}
        if evaluator is not None:
            with clock.excluded():
                point["success"] = evaluator(make_policy, params)["success_rate"]
        curve.append(point)
        if progress:
            progress(point)

    with clock:
        make_policy, params, _ = ppo.train(
            environment=env,
            seed=seed,
            network_factory=functools.partial(ppo_networks.make_ppo_networks, **network),
            policy_params_fn=on_params,
            **config,
        )
    split = clock.split()
    seconds = {
        "train_s": split["run_s"],
        "compile_s": split["compile_s"],
        "evaluation_s": split["excluded_s"],
        "wall_s": split["wall_s"],
    }
    return make_policy, params, curve, seconds


class Evaluator:
    """:func:`evaluate` compiled once per policy function: ``Evaluator(task, n)(make_policy, params)``."""

    def __init__(self, task: str = "hover", num_episodes: int = 1000, seed: int = 123, env_kwargs: dict | None = None):
        self.task, self.num_episodes, self.seed = task, num_episodes, seed
        self.env = make_env(task, **(env_kwargs or {}))
        self._runs = {}

    def _run(self, make_policy):
        env, spec, n = self.env, TASKS[self.task], self.num_episodes
        reset, step = jax.vmap(env.reset), jax.vmap(env.step)

        @jax.jit
        def run(params, key):
            policy = make_policy(params, deterministic=True)
            state = reset(jax.random.split(key, n))

            def body(carry, k):
                s, alive = carry
                a, _ = jax.vmap(policy)(s.obs, jax.random.split(k, n))
                s = step(s, a)
                alive = alive & (s.done == 0)
                return (s, alive), (s.metrics["distance"], alive, s.pipeline_state.vehicle.pos[:, 2])

            _, (dist, alive, z) = jax.lax.scan(body, (state, jnp.ones(n, bool)), jax.random.split(key, spec["steps"]))
            return dist, alive, state.metrics["distance"], z

        return run

    def __call__(self, make_policy, params) -> dict:
        if make_policy not in self._runs:
            self._runs[make_policy] = self._run(make_policy)
        env, spec, task = self.env, TASKS[self.task], self.task
        dist, alive, start, z = map(np.asarray, self._runs[make_policy](params, jax.random.PRNGKey(self.seed)))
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
            "episodes": self.num_episodes,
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


def evaluate(
    make_policy, params, num_episodes: int = 1000, seed: int = 123, env_kwargs: dict | None = None, task: str = "hover"
) -> dict:
    """Fly the deterministic policy from ``num_episodes`` random starts; success statistics."""
    return Evaluator(task, num_episodes, seed, env_kwargs)(make_policy, params)


def load_policy(path: Path, task: str = "hover", action: str = "rotor"):
    """``(make_policy, params)`` from a ``policy.params`` this script saved (the task's networks)."""
    from brax.training.acme import running_statistics

    env = make_env(task, action=action)
    networks = ppo_networks.make_ppo_networks(
        env.observation_size,
        env.action_size,
        preprocess_observations_fn=running_statistics.normalize,
        **settings(task)[1],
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
    """Success (%) of the evaluation against training seconds (compilation and evaluations left out)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray([c["train_s"] for c in curve])
    success = 100 * np.asarray([c.get("success", np.nan) for c in curve])
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(t, success, marker="o")
    for c, x, y in zip(curve, t, success):
        ax.annotate(f"{c['step'] / 1e6:.1f} M", (x, y), textcoords="offset points", xytext=(3, -10), fontsize=7)
    ax.axhline(95, color="0.5", lw=0.8, ls="--", label="95 %")
    ax.set_xlabel("training seconds (compilation and evaluations left out)")
    ax.set_ylabel("success on the evaluation (%)")
    ax.set_ylim(-2, 102)
    ax.set_title(title)
    ax.legend(loc="lower right")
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
    ap.add_argument(
        "--cpu-devices",
        type=int,
        default=CPU_DEVICES,
        help="on the CPU, split it into this many XLA devices for brax's data-parallel PPO (default: %(default)s; "
        "read before JAX starts, so only when run as a script)",
    )
    ap.add_argument("--timesteps", type=int, help="environment steps (default: the task's settings, 2 M for hover)")
    ap.add_argument("--episodes", type=int, default=1000, help="evaluation episodes")
    ap.add_argument(
        "--evals", type=int, help="evaluations during training (points of the success curve; default: the task's)"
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

    config = settings(args.task)[0]
    timesteps = config["num_timesteps"] if args.timesteps is None else args.timesteps
    evals = config["num_evals"] if args.evals is None else args.evals
    if timesteps < 1 or evals < 1:
        ap.error(f"--timesteps {timesteps}, --evals {evals}: expected both >= 1")

    def progress(point):
        print(
            f"  {point['step']:>10,d} steps  {point['train_s']:7.1f} s  success {100 * point['success']:5.1f} %",
            flush=True,
        )

    devices = jax.local_devices()
    print(
        f"training brax PPO on quadjax_{args.task} ({args.action} actions), {timesteps:,d} steps, seed {args.seed}, "
        f"over {len(devices)} {devices[0].platform.upper()} device{'s' if len(devices) > 1 else ''}"
    )
    env_kwargs = dict(action=args.action)
    evaluator = Evaluator(args.task, args.episodes, env_kwargs=env_kwargs)  # the curve's, compiled once
    make_policy, params, curve, seconds = train(
        args.seed,
        env_kwargs,
        progress=progress,
        task=args.task,
        evaluator=evaluator,
        num_timesteps=timesteps,
        num_evals=evals,
    )
    if eval_kwargs != env_kwargs:  # under wind or observation noise
        evaluator = Evaluator(args.task, args.episodes, env_kwargs=eval_kwargs)
    result = evaluator(make_policy, params)
    result.update(
        action=args.action,
        train_seconds=round(seconds["train_s"], 1),
        compile_seconds=round(seconds["compile_s"], 1),
        curve_evaluation_seconds=round(seconds["evaluation_s"], 1),
        wall_seconds=round(seconds["wall_s"], 1),
        timesteps=curve[-1]["step"],
        seed=args.seed,
        devices=f"{len(devices)} x {devices[0].device_kind}",
        steps_per_second=round(curve[-1]["step"] / seconds["train_s"]),
        curve=curve,
    )
    brax_model.save_params(str(args.out / "policy.params"), params)
    if args.export:
        print(f"wrote {export_policy_c(args.export, params, make_env(args.task, action=args.action))}")
    plot_curve(curve, args.out / "training_curve.png", f"brax PPO on quadjax_{args.task}")
    (args.out / "evaluation.json").write_text(json.dumps(result, indent=2))
    print(
        f"trained in {seconds['train_s']:.1f} s ({result['steps_per_second']:,d} env steps/s incl. the updates); "
        f"left out: compiling {seconds['compile_s']:.1f} s, the curve's evaluations {seconds['evaluation_s']:.1f} s"
    )
    print(_report(result))
    print(f"wrote {args.out}/training_curve.png, policy.params, evaluation.json")
    return result


if __name__ == "__main__":
    main()
