"""brax environments: physics equal the core simulator, randomisation, termination, wrappers, sharding, PPO.

brax lives in the ``rl`` extra (it bounds jax below 0.10); ``make test`` runs
this file in that environment (``.venv-rl``) and the rest of the suite in the
default one, where these tests are skipped.
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytest.importorskip("brax", reason="brax is in the rl extra; `make test` runs this file in .venv-rl")

import brax.envs  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from brax.envs.wrappers import training as wrappers  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax import envs as qenvs  # noqa: E402
from quadjax import rotations as rot  # noqa: E402

F64 = jnp.float64
KEY = jax.random.PRNGKey(0)
NONE = qenvs.Randomization()


def _env(cls=qenvs.Hover, **kw):
    kw.setdefault("dtype", F64)
    return cls(**kw)


def test_registered_and_sizes():
    for name, cls in qenvs.ENVS.items():
        env = brax.envs.get_environment(name, action="ctbr")
        assert isinstance(env, cls) and env.action_mode == "ctbr"
        s = env.reset(KEY)
        assert s.obs.shape == (env.observation_size,) and env.action_size == 4
        assert s.obs.dtype == jnp.float32  # float32 by default
    assert qenvs.Figure8().observation_size == 25


@pytest.mark.parametrize("action", ["rotor", "ctbr"])
def test_zero_action_hovers_the_nominal_vehicle(action):
    # No randomisation, start on the target, level: a = 0 is hover, so nothing moves (float64, < 1e-9 m).
    env = _env(action=action, randomization=NONE, start_radius=0.0, start_tilt=0.0)
    s = env.reset(KEY)
    step = jax.jit(env.step)
    for _ in range(50):
        s = step(s, jnp.zeros(4))
    assert float(s.metrics["distance"]) < 1e-9
    assert float(s.done) == 0.0
    assert float(s.reward) == pytest.approx(2.0, abs=1e-9)  # both position terms at their maximum, no penalty


def test_env_step_equals_core_rollout():
    # One control period of the env = `substeps` core steps with the same held commands, the
    # episode's sampled parameters and wind: an independent path through quadjax.rollout.
    rand = qenvs.Randomization(mass=0.1, thrust_coef=0.1, moment_coef=0.1, inertia=0.12, motor_tau=0.3, wind=0.05)
    env = _env(randomization=rand)
    s = env.reset(jax.random.PRNGKey(3))
    a = jnp.array([0.2, -0.1, 0.05, 0.3])
    s1 = env.step(s, a)
    qs = s.pipeline_state
    p0 = env.nominal
    u = qj.thrust_to_command(p0, (1 + a) * p0.mass * p0.gravity / 4)
    ref = qj.rollout(
        env.model,
        qs.params,
        qs.vehicle,
        u,
        env.control_dt / env.substeps,
        num_steps=env.substeps,
        trajectory=False,
        ext_force=qs.wind,
    )
    for name in ("pos", "vel", "quat", "omega", "rotor"):
        np.testing.assert_allclose(getattr(s1.pipeline_state.vehicle, name), getattr(ref, name), rtol=1e-12, atol=1e-12)
    assert float(jnp.linalg.norm(qs.wind)) > 0


def test_observation_layout_and_rotation():
    env = _env(randomization=NONE)
    s = env.step(env.reset(KEY), jnp.array([0.1, 0.0, -0.1, 0.0]))
    v, o = s.pipeline_state.vehicle, s.obs
    np.testing.assert_allclose(o[0:3], v.pos - s.pipeline_state.target, atol=1e-12)
    np.testing.assert_allclose(o[3:6], v.vel, atol=1e-12)
    np.testing.assert_allclose(o[6:15].reshape(3, 3), rot.quat_to_rotmat(v.quat), atol=1e-12)
    np.testing.assert_allclose(o[15:18], v.omega, atol=1e-12)
    np.testing.assert_allclose(o[18:22], [0.1, 0.0, -0.1, 0.0], atol=1e-12)


def test_observation_noise_has_the_stated_std():
    noise = qenvs.ObservationNoise(pos=0.01, vel=0.0, rot=0.0, omega=0.1)
    clean, noisy = _env(randomization=NONE), _env(randomization=NONE, obs_noise=noise)
    keys = jax.random.split(KEY, 4000)
    d = jax.vmap(noisy.reset)(keys).obs - jax.vmap(clean.reset)(keys).obs
    # 4000 samples x 3 components: the sample std is within 5 % of the true one.
    assert np.std(d[:, 0:3]) == pytest.approx(0.01, rel=0.05)
    assert np.std(d[:, 15:18]) == pytest.approx(0.1, rel=0.05)
    assert np.abs(d[:, 3:15]).max() == 0.0


def test_randomization_in_state_within_ranges():
    rand = qenvs.Randomization(mass=0.1, thrust_coef=0.05, moment_coef=0.2, inertia=0.1, motor_tau=0.3, wind=0.02)
    env = _env(randomization=rand)
    nominal = jax.tree.map(np.asarray, env.nominal)
    states = jax.vmap(env.reset)(jax.random.split(KEY, 2000))
    p = states.pipeline_state.params
    for name, f in (("mass", 0.1), ("thrust_coef", 0.05), ("moment_coef", 0.2), ("tau_up", 0.3)):
        ratio = np.asarray(getattr(p, name)) / getattr(nominal, name)
        assert ratio.min() >= 1 - f - 1e-12 and ratio.max() <= 1 + f + 1e-12, name
        assert ratio.min() < 1 - 0.9 * f and ratio.max() > 1 + 0.9 * f, name  # the range is covered
    np.testing.assert_array_equal(p.tau_up, p.tau_down)
    ratio = np.asarray(p.inertia) / nominal.inertia
    assert np.abs(ratio - 1).max() <= 0.1 + 1e-12
    assert abs(np.corrcoef(ratio[:, 0], ratio[:, 1])[0, 1]) < 0.1  # axes drawn independently
    inertia = np.asarray(p.inertia)
    assert (inertia.sum(axis=1, keepdims=True) - 2 * inertia > 0).all()  # every draw is a physical inertia
    wind = np.linalg.norm(states.pipeline_state.wind, axis=-1)
    assert wind.max() <= 0.02 + 1e-12 and wind.max() > 0.019
    # The env is never mutated, and resets are a pure function of the key.
    assert jax.tree.all(jax.tree.map(lambda a, b: np.array_equal(a, b), jax.tree.map(np.asarray, env.nominal), nominal))
    again = env.reset(jax.random.split(KEY, 2000)[7])
    np.testing.assert_array_equal(again.pipeline_state.params.mass, p.mass[7])


def test_hover_starts_within_radius_and_tilt():
    env = _env()
    qs = jax.vmap(env.reset)(jax.random.split(KEY, 3000)).pipeline_state
    dist = np.linalg.norm(qs.vehicle.pos, axis=-1)
    tilt = np.rad2deg(2 * np.arccos(np.clip(np.abs(qs.vehicle.quat[:, 0]), 0, 1)))  # full rotation angle
    assert dist.max() <= 0.5 + 1e-12 and dist.max() > 0.48
    assert tilt.max() <= 30 + 1e-9 and tilt.max() > 29
    np.testing.assert_allclose(np.linalg.norm(qs.vehicle.quat, axis=-1), 1.0, atol=1e-12)
    assert np.abs(qs.vehicle.vel).max() == 0.0


def test_reach_and_figure8_references():
    reach = _env(qenvs.Reach, target_radius=1.0)
    qs = jax.vmap(reach.reset)(jax.random.split(KEY, 1000)).pipeline_state
    assert np.linalg.norm(qs.target, axis=-1).max() <= 1.0 + 1e-12
    assert np.linalg.norm(qs.vehicle.pos, axis=-1).max() <= 0.05 + 1e-12
    f8 = _env(qenvs.Figure8, start_radius=0.0, start_tilt=0.0, randomization=NONE)
    s = f8.reset(KEY)
    t0 = float(s.pipeline_state.phase)
    ref = qj.control.figure_eight(t0, height=0.0)
    np.testing.assert_allclose(s.pipeline_state.vehicle.pos, ref.pos, atol=1e-12)
    np.testing.assert_allclose(s.pipeline_state.vehicle.vel, ref.vel, atol=1e-12)
    np.testing.assert_allclose(s.obs[22:25], ref.vel, atol=1e-12)  # reference velocity appended
    s = f8.step(s, jnp.zeros(4))
    ref = qj.control.figure_eight(t0 + 0.02, height=0.0)
    np.testing.assert_allclose(s.obs[0:3], s.pipeline_state.vehicle.pos - ref.pos, atol=1e-12)


def test_ctbr_actions_follow_the_documented_signs():
    env = _env(action="ctbr", randomization=NONE, start_radius=0.0, start_tilt=0.0)
    s = env.reset(KEY)
    step = jax.jit(env.step)
    for axis in range(3):
        # The rate loop (P, k = 25 / 25 / 8 1/s) behind a 70 ms motor lag is an underdamped
        # second-order system with no steady-state error: after 1 s it holds the commanded rate.
        a = jnp.zeros(4).at[1 + axis].set(0.05)
        s1 = s
        for _ in range(50):
            s1 = step(s1, a)
        w = np.asarray(s1.pipeline_state.vehicle.omega)
        target = 0.05 * env.max_rate[axis]
        assert w[axis] == pytest.approx(target, rel=0.03), (axis, w)
        assert np.abs(np.delete(w, axis)).max() < 1e-3 * target
    up = s
    for _ in range(25):  # 0.5 s at +10 % thrust: climbs, starting from rest
        up = step(up, jnp.array([0.1, 0.0, 0.0, 0.0]))
    assert float(up.pipeline_state.vehicle.vel[2]) > 0.2


def test_termination_far_upside_down_and_crash_reward():
    env = _env(randomization=NONE, start_radius=0.0, start_tilt=0.0)
    s = env.reset(KEY)
    far = s.replace(
        pipeline_state=s.pipeline_state.replace(
            vehicle=s.pipeline_state.vehicle.replace(pos=jnp.array([0.0, 0.0, 2.5]))
        )
    )
    out = env.step(far, jnp.zeros(4))
    assert float(out.done) == 1.0 and float(out.reward) == -env.weights.crash
    flipped = s.replace(
        pipeline_state=s.pipeline_state.replace(
            vehicle=s.pipeline_state.vehicle.replace(quat=jnp.array([0.0, 1.0, 0.0, 0.0]))
        )
    )
    assert float(env.step(flipped, jnp.zeros(4)).done) == 1.0
    nan = s.replace(
        pipeline_state=s.pipeline_state.replace(
            vehicle=s.pipeline_state.vehicle.replace(vel=jnp.array([np.nan, 0.0, 0.0]))
        )
    )
    out = env.step(nan, jnp.zeros(4))
    assert float(out.done) == 1.0 and np.isfinite(np.asarray(out.obs)).all()
    # A NaN action: the episode ends with a finite crash reward and a finite observation.
    out = env.step(s, jnp.array([np.nan, 0.0, 0.0, 0.0]))
    assert float(out.done) == 1.0 and float(out.reward) == -env.weights.crash
    assert np.isfinite(np.asarray(out.obs)).all()


def _run_to_truncation(env, episode_length):
    """Reset 8 envs, run a constant action to the end of the episode; (first state, last state, jitted step)."""
    first = jax.jit(env.reset)(jax.random.split(KEY, 8))
    step = jax.jit(env.step)
    s = first
    for _ in range(episode_length):
        s = step(s, jnp.full((8, 4), 0.3))
    np.testing.assert_array_equal(s.done, 1.0)
    np.testing.assert_array_equal(s.info["truncation"], 1.0)
    return first, s, step


def test_brax_training_wrappers_episode_and_autoreset():
    s0, s, step = _run_to_truncation(wrappers.wrap(_env(), episode_length=5), 5)
    first = s0.pipeline_state.vehicle.pos
    np.testing.assert_allclose(s.pipeline_state.vehicle.pos, first)  # auto-reset to the episode's first state
    assert s.info["episode_metrics"]["length"].tolist() == [5.0] * 8
    s = step(s, jnp.full((8, 4), 0.3))
    assert float(s.done.max()) == 0.0 and s.info["steps"].tolist() == [1.0] * 8


def test_fresh_reset_wrapper_draws_new_episodes():
    env = qenvs.wrap_for_training(_env(randomization=qenvs.DEFAULT_RANDOMIZATION), episode_length=3)
    s0, s, step = _run_to_truncation(env, 3)
    first = s0.pipeline_state
    new = s.pipeline_state
    # Restarted (time 0, at rest, the reset's observation) but from new draws, unlike brax's AutoResetWrapper.
    np.testing.assert_array_equal(new.time, 0.0)
    np.testing.assert_array_equal(new.vehicle.vel, 0.0)
    assert (np.asarray(new.params.mass) != np.asarray(first.params.mass)).all()
    assert (np.linalg.norm(new.vehicle.pos - first.vehicle.pos, axis=-1) > 1e-6).all()
    assert np.linalg.norm(new.vehicle.pos, axis=-1).max() <= 0.5 + 1e-12
    np.testing.assert_allclose(s.obs[:, 0:3], new.vehicle.pos - new.target, atol=1e-12)
    s2 = step(s, jnp.full((8, 4), 0.3))  # the next step counts from the new episode
    assert s2.info["steps"].tolist() == [1.0] * 8 and float(s2.done.max()) == 0.0
    np.testing.assert_allclose(s2.pipeline_state.time, 0.02)
    with pytest.raises(NotImplementedError, match="randomise their parameters themselves"):
        qenvs.wrap_for_training(_env(), randomization_fn=lambda sys, rng: (sys, None))


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="action = 'thrust'"):
        qenvs.Hover(action="thrust")
    with pytest.raises(ValueError, match="control_dt = 0"):
        qenvs.Hover(control_dt=0)
    with pytest.raises(ValueError, match="substeps = 0"):
        qenvs.Hover(substeps=0)
    with pytest.raises(ValueError, match=r"Randomization.mass = 1.5: expected < 1"):
        qenvs.Randomization(mass=1.5)
    with pytest.raises(ValueError, match=r"Randomization.wind = -1"):
        qenvs.Randomization(wind=-1.0)
    with pytest.raises(ValueError, match=r"ObservationNoise.pos = nan"):
        qenvs.ObservationNoise(pos=float("nan"))
    with pytest.raises(TypeError, match=r"randomization = 'x': expected a quadjax.envs.Randomization"):
        qenvs.Hover(randomization="x")
    with pytest.raises(ValueError, match="preset = 'no_such_preset'"):
        qenvs.Hover("no_such_preset")
    with pytest.raises(ValueError, match=r"Randomization.inertia = 0.2 can draw inertias that break the triangle"):
        qenvs.Hover(randomization=qenvs.Randomization(inertia=0.2))
    env = qenvs.Hover()
    with pytest.raises(ValueError, match=r"action has shape \(8, 4\), expected \(4,\)"):
        env.step(env.reset(KEY), jnp.zeros((8, 4)))


def test_body_rate_command_signs():
    # The rate loop alone: no rate error and m g of thrust is hover; a positive rate error
    # produces a positive torque about that axis (checked through the core's wrench model).
    model, p = qj.Model(), qj.preset("crazyflie21", dtype=F64)
    u = qj.control.body_rate_command(model, p, p.mass * p.gravity, jnp.zeros(3), jnp.zeros(3))
    np.testing.assert_allclose(u, qj.hover_command(p) * np.ones(4), rtol=1e-9)
    for axis in range(3):
        cmd = jnp.zeros(3).at[axis].set(1.0)
        u = qj.control.body_rate_command(model, p, p.mass * p.gravity, cmd, jnp.zeros(3))
        force, torque = qj.dynamics.body_wrench(model, p, u, jnp.zeros(4), jnp.zeros(3))
        assert (
            float(torque[axis]) > 0
            and np.abs(np.delete(np.asarray(torque), axis)).max() < 1e-9 * abs(float(torque[axis])) + 1e-15
        )
        expected = 25.0 if axis < 2 else 8.0
        assert float(torque[axis]) == pytest.approx(float(p.inertia[axis]) * expected, rel=1e-6)


def _run(script: str, devices: int = 1, timeout: int = 600) -> str:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    if devices > 1:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(script)], env=env, capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def test_mesh_wrapper_sharded_equals_unsharded():
    out = _run(
        """
        import jax, jax.numpy as jnp, numpy as np
        import quadjax as qj
        from quadjax import envs as qenvs
        from brax.envs.wrappers import training as W
        assert len(jax.devices()) == 4
        env = qenvs.Hover(randomization=qenvs.Randomization(mass=0.1, wind=0.02))
        plain = W.wrap(env, episode_length=20)
        mesh = qj.vehicle_mesh()
        sharded = qenvs.MeshWrapper(W.wrap(env, episode_length=20), mesh)
        keys = jax.random.split(jax.random.PRNGKey(0), 8)
        a = jax.random.uniform(jax.random.PRNGKey(1), (30, 8, 4), minval=-0.3, maxval=0.3)

        def run(e):
            @jax.jit
            def go(keys, a):
                s = e.reset(keys)
                s, obs = jax.lax.scan(lambda s, u: (lambda n: (n, n.obs))(e.step(s, u)), s, a)
                return s, obs
            return go(keys, a)

        (s0, o0), (s1, o1) = run(plain), run(sharded)
        assert len(s1.obs.sharding.device_set) == 4, s1.obs.sharding
        np.testing.assert_allclose(np.asarray(o0), np.asarray(o1), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(np.asarray(s0.pipeline_state.vehicle.pos), np.asarray(s1.pipeline_state.vehicle.pos), rtol=1e-6, atol=1e-6)
        try:
            jax.jit(sharded.reset)(jax.random.split(jax.random.PRNGKey(0), 6))
        except ValueError as e:
            assert "not divisible" in str(e)
        else:
            raise AssertionError("expected a ValueError")
        print("MESH-OK")
        """,
        devices=4,
    )
    assert "MESH-OK" in out


def test_train_hover_example_runs(tmp_path):
    # The example end to end at a tiny budget: trains, evaluates, writes its three files.
    example = os.path.join(os.path.dirname(__file__), "..", "examples", "train_hover_ppo.py")
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, example, "--timesteps", "131072", "--evals", "2", "--episodes", "64", "--out", str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "evaluation on 64 episodes" in proc.stdout
    result = json.loads((tmp_path / "evaluation.json").read_text())
    assert result["episodes"] == 64 and 0.0 <= result["success_rate"] <= 1.0
    # The success curve: one point per evaluation, training seconds rising, compilation reported apart.
    curve = result["curve"]
    assert len(curve) >= 2 and all(0.0 <= c["success"] <= 1.0 for c in curve)
    assert curve[0]["step"] == 0 and curve[-1]["step"] >= 131072
    assert all(b["train_s"] >= a["train_s"] for a, b in zip(curve, curve[1:]))
    assert result["compile_seconds"] > 0 and result["train_seconds"] > 0
    assert result["train_seconds"] + result["compile_seconds"] + result["curve_evaluation_seconds"] == pytest.approx(
        result["wall_seconds"], abs=0.2
    )
    assert "left out: compiling" in proc.stdout
    assert (tmp_path / "training_curve.png").stat().st_size > 1000
    assert (tmp_path / "policy.params").stat().st_size > 1000
    # The saved policy loads and evaluates again (here under wind and observation noise).
    proc = subprocess.run(
        [
            sys.executable,
            example,
            "--evaluate",
            str(tmp_path / "policy.params"),
            "--episodes",
            "16",
            "--wind",
            "0.01",
            "--obs-noise",
            "0.002",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "evaluation on 16 episodes" in proc.stdout and "wind up to 0.01 N" in proc.stdout


def test_gymnasium_vector_env_same_step_autoreset():
    gym_vector = pytest.importorskip("quadjax.envs.gym_vector", reason="gymnasium is in the rl extra")
    from gymnasium.vector import AutoresetMode

    venv = gym_vector.GymVectorEnv(
        qenvs.Hover(), num_envs=6, episode_length=3, seed=1, autoreset_mode=AutoresetMode.SAME_STEP
    )
    assert venv.metadata["autoreset_mode"].value == "SameStep"
    obs, info = venv.reset()
    assert obs.shape == (6, 22) and obs.dtype == np.float32 and venv.action_space.shape == (6, 4)
    again, _ = venv.reset(seed=1)
    np.testing.assert_array_equal(obs, again)  # reset is a function of the seed
    # The first step equals the brax env stepped directly from the same states.
    state0 = venv._state
    actions = np.full((6, 4), 0.1, np.float32)
    obs1, reward, terminated, truncated, info = venv.step(actions)
    ref = jax.vmap(venv.env.step)(state0, jnp.asarray(actions))
    np.testing.assert_allclose(obs1, ref.obs, rtol=1e-6)
    np.testing.assert_allclose(reward, ref.reward, rtol=1e-6)
    assert not terminated.any() and not truncated.any() and not info["_final_obs"].any()
    venv.step(actions)
    obs3, _, terminated, truncated, info = venv.step(actions)
    assert truncated.all() and not terminated.any() and info["_final_obs"].all()
    assert not np.allclose(info["final_obs"], obs3)  # the returned obs starts the next episode
    np.testing.assert_allclose(np.linalg.norm(obs3[:, 3:6], axis=1), 0.0)  # fresh starts are at rest
    with pytest.raises(ValueError, match=r"actions has shape \(4,\), expected \(6, 4\)"):
        venv.step(np.zeros(4))
    with pytest.raises(ValueError, match="num_envs = 0"):
        gym_vector.GymVectorEnv(qenvs.Hover(), num_envs=0)


def test_gymnasium_vector_env_next_step_autoreset_under_gymnasiums_wrappers():
    """The default, NEXT_STEP: the finishing step returns the last observation, the next one the reset (reward 0,
    no flags, action ignored); gymnasium's own vector wrappers accept it and count the episodes."""
    gym_vector = pytest.importorskip("quadjax.envs.gym_vector", reason="gymnasium is in the rl extra")
    from gymnasium.vector import AutoresetMode
    from gymnasium.wrappers import vector as W

    venv = gym_vector.GymVectorEnv(qenvs.Hover(), num_envs=4, episode_length=3, seed=2)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    venv.reset()
    a = np.full((4, 4), 0.1, np.float32)
    for _ in range(2):
        venv.step(a)
    last, _, terminated, truncated, info = venv.step(a)
    assert truncated.all() and not terminated.any() and info == {}
    first, reward, terminated, truncated, _ = venv.step(np.full((4, 4), 0.9, np.float32))  # the action is ignored
    assert not (terminated.any() or truncated.any()) and np.all(reward == 0.0)
    np.testing.assert_allclose(np.linalg.norm(first[:, 3:6], axis=1), 0.0)  # a fresh start, at rest
    assert not np.allclose(first, last)
    # gymnasium's vector wrappers, stacked as a torch PPO script stacks them, and a plain rollout loop over them.
    wrapped = W.NormalizeReward(W.NormalizeObservation(W.ClipAction(W.RecordEpisodeStatistics(venv))))
    obs, _ = wrapped.reset(seed=3)
    rng = np.random.default_rng(0)
    episodes = 0
    for _ in range(12):
        obs, reward, terminated, truncated, info = wrapped.step(rng.uniform(-2, 2, (4, 4)).astype(np.float32))
        assert obs.shape == (4, 22) and np.isfinite(obs).all() and np.isfinite(reward).all()
        if "episode" in info:
            episodes += int(info["_episode"].sum())
            assert np.all(info["episode"]["l"][info["_episode"]] <= 3)
    assert episodes >= 8  # episodes of at most 3 steps, plus the reset steps: at least two per env in 12 steps
    # The RL page's gymnasium block as written (at 8 environments).
    page = open(os.path.join(os.path.dirname(__file__), "..", "docs", "rl.md")).read()
    code = page.split("**gymnasium.**", 1)[1].split("```python", 1)[1].split("```", 1)[0]
    scope: dict = {}
    exec(code.replace("num_envs=1024", "num_envs=8"), scope)
    assert scope["obs"].shape == (8, 22) and np.isfinite(scope["reward"]).all()


def test_example_evaluation_fails_a_policy_that_does_nothing():
    # The success criterion of the PPO example is not trivially met: holding a = 0 from the
    # randomised starts leaves almost every episode outside 5 cm (or crashed).
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "examples"))
    import train_hover_ppo

    def make_policy(params, deterministic=True):
        return lambda obs, key: (jnp.zeros(4, obs.dtype), {})

    result = train_hover_ppo.evaluate(make_policy, None, num_episodes=200)
    assert result["episodes"] == 200 and result["success_rate"] < 0.02, result
    assert result["start_distance_m"]["max"] <= 0.5 + 1e-6


def test_docs_ppo_block_improves_the_hover_reward_and_reproduces():
    # The RL page's brax block as written, at a small training budget (600 k steps, four evaluations), in a
    # fresh float32 interpreter, run twice: the evaluation reward rises (measured -8.3 to +87.8), and the same
    # seed gives the same rewards and policy bit for bit (the second run reuses the first one's compilation).
    page = open(os.path.join(os.path.dirname(__file__), "..", "docs", "rl.md")).read()
    code = page.split("```python", 1)[1].split("```", 1)[0]
    assert "num_timesteps=2_000_000," in code
    code = code.replace(
        "num_timesteps=2_000_000,",
        "num_timesteps=600_000, num_evals=4, progress_fn=lambda step, m: rewards.append(float(m['eval/episode_reward'])),",
    )
    out = _run(
        f"""
        import jax, numpy as np
        runs = []
        for _ in range(2):
            scope = {{"rewards": []}}
            exec({code!r}, scope)
            runs.append(scope)
        first, second = runs
        same = all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(first["params"]), jax.tree.leaves(second["params"])))
        print("REWARDS", *first["rewards"])
        print("SAME", first["rewards"] == second["rewards"] and same)
        policy, env = first["policy"], first["env"]
        print("ACTION", policy(env.reset(jax.random.PRNGKey(0)).obs, jax.random.PRNGKey(1))[0].shape)
        """
    )
    rewards = [float(x) for x in out.split("REWARDS")[1].split("\n")[0].split()]
    assert len(rewards) == 4
    assert rewards[-1] > rewards[0] + 5.0, rewards
    assert "SAME True" in out, out
    assert "ACTION (4,)" in out, out


def test_takeoff_starts_at_rest_on_the_ground_and_can_leave_it():
    env = _env(qenvs.TakeOff, randomization=NONE)
    s = env.reset(jax.random.PRNGKey(2))
    v = s.pipeline_state.vehicle
    assert float(v.pos[2]) == pytest.approx(env.rest_z, abs=1e-12) and -2e-3 < env.rest_z < 0.0
    assert float(jnp.linalg.norm(v.pos[:2])) <= env.start_radius and float(jnp.abs(v.rotor).max()) == 0.0
    assert float(s.obs[2]) == pytest.approx(env.rest_z - env.height)  # 1 m below the target
    step = jax.jit(env.step)
    idle = s
    for _ in range(50):  # motors off for 1 s: it stays where it is (the ground carries it)
        idle = step(idle, -jnp.ones(4))
    assert float(jnp.abs(idle.pipeline_state.vehicle.pos - v.pos).max()) < 1e-9 and float(idle.done) == 0.0
    climb = s
    for _ in range(50):  # 30 % more than hover thrust for 1 s: off the ground, climbing
        climb = step(climb, 0.3 * jnp.ones(4))
    assert float(climb.pipeline_state.vehicle.pos[2]) > 0.3 and float(climb.done) == 0.0
    with pytest.raises(ValueError, match=r"2 zeta omega dt = .* > 2.5"):
        qenvs.TakeOff(ground=qj.model.Ground(frequency=60.0))
    with pytest.raises(ValueError, match=r"air_starts = 1.5: expected a fraction of episodes in \[0, 1\]"):
        qenvs.TakeOff(air_starts=1.5)


def test_land_ends_a_hard_touchdown_and_keeps_a_soft_one():
    env = _env(qenvs.Land, randomization=NONE)
    s = env.reset(jax.random.PRNGKey(4))
    v = s.pipeline_state.vehicle
    assert float(v.pos[2]) == pytest.approx(env.height) and float(jnp.linalg.norm(v.pos[:2])) <= env.start_radius
    np.testing.assert_allclose(np.asarray(v.rotor), float(qj.params.hover_command(env.nominal)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(s.pipeline_state.target), [0.0, 0.0, env.rest_z], atol=1e-7)
    step = jax.jit(env.step)
    # Motors off from 1 m: about 4.4 m/s at the ground, above the 0.5 m/s limit: the touchdown ends the episode.
    drop, t = s, 0
    while float(drop.done) == 0.0 and t < 50:
        drop, t = step(drop, -jnp.ones(4)), t + 1
    assert float(drop.done) == 1.0 and float(drop.reward) == -env.weights.crash
    assert float(drop.pipeline_state.vehicle.pos[2]) <= 0.0 and 20 < t < 30  # at the ground after ~0.45 s
    # From 3 cm up, 10 % below hover thrust for 0.5 s (a touchdown at ~0.2 m/s), then motors off: it sits on the
    # ground at its rest height.
    low = s.replace(pipeline_state=s.pipeline_state.replace(vehicle=v.replace(pos=v.pos.at[2].set(0.03))))
    for k in range(50):
        low = step(low, (-0.1 if k < 25 else -1.0) * jnp.ones(4))
        assert float(low.done) == 0.0
    assert float(low.pipeline_state.vehicle.pos[2]) == pytest.approx(env.rest_z, abs=2e-3)
    assert abs(float(low.pipeline_state.vehicle.vel[2])) < 1e-3
    # On the ground each step earns landed_bonus on top of the common reward (the same step without it).
    plain = _env(qenvs.Land, randomization=NONE, landed_bonus=0.0)
    with_bonus, without = step(low, -0.1 * jnp.ones(4)), jax.jit(plain.step)(low, -0.1 * jnp.ones(4))
    assert float(with_bonus.reward) - float(without.reward) == pytest.approx(env.landed_bonus, abs=1e-6)
    for bad, match in (
        (dict(touchdown_speed=0.0), "touchdown_speed = 0.0: expected a speed > 0 m/s"),
        (dict(height=-1.0), "height = -1.0: expected a height > 0 m"),
        (dict(start_radius=-0.1), "start_radius = -0.1: expected a radius >= 0 m"),
        (dict(landed_bonus=-1.0), "landed_bonus = -1.0: expected a reward >= 0"),
    ):
        with pytest.raises(ValueError, match=match):
            qenvs.Land(**bad)


def test_takeoff_curriculum_starts_a_fraction_in_the_air_at_hover():
    """air_starts = 0.5: about half the episodes start between the ground and the target, rotors at hover, at
    rest and level; the rest on the ground with the motors off."""
    env = _env(qenvs.TakeOff, randomization=NONE, air_starts=0.5)
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 400))
    v = s.pipeline_state.vehicle
    z, rotor = np.asarray(v.pos[:, 2]), np.asarray(v.rotor)
    air = z > env.rest_z + 1e-9
    assert 0.4 < air.mean() < 0.6 and z.max() < env.height
    hover = float(qj.params.hover_command(env.nominal))
    np.testing.assert_allclose(rotor[air], hover, rtol=1e-6)
    assert np.all(rotor[~air] == 0.0) and np.allclose(z[~air], env.rest_z, atol=1e-12)
    assert np.abs(np.asarray(v.vel)).max() == 0.0 and np.allclose(np.asarray(v.quat[:, 0]), 1.0)
    # A start in the air holds its height at hover thrust for a moment (no ground under it yet).
    i = int(np.flatnonzero(air & (z > 0.3))[0])
    one = jax.tree.map(lambda x: x[i], s)
    step = jax.jit(env.step)
    for _ in range(10):
        one = step(one, jnp.zeros(4))
    assert abs(float(one.pipeline_state.vehicle.pos[2]) - z[i]) < 0.01 and float(one.done) == 0.0


def test_a_plain_ppo_loop_runs_against_the_gymnasium_vector_api():
    """A minimal PPO written against the gymnasium vector API only, as a torch user writes it (numpy in and
    out; here the update is JAX instead of torch): rollouts of 8 envs x 16 steps through gymnasium's
    wrappers, NEXT_STEP resets masked out of the batch (the step after a finished episode carries no
    transition), GAE, three updates of a linear Gaussian policy with the clipped objective. Each update
    lowers that update's PPO loss on its own batch, and everything stays finite."""
    pytest.importorskip("quadjax.envs.gym_vector", reason="gymnasium is in the rl extra")
    import optax
    from gymnasium.wrappers import vector as W

    from quadjax.envs.gym_vector import GymVectorEnv

    n, steps, gamma, lam, clip = 8, 16, 0.99, 0.95, 0.2
    venv = W.NormalizeObservation(W.RecordEpisodeStatistics(GymVectorEnv(qenvs.Hover(), n, episode_length=10, seed=0)))
    obs_dim, act_dim = venv.single_observation_space.shape[0], venv.single_action_space.shape[0]
    params = {
        "w": jnp.zeros((obs_dim, act_dim), jnp.float32),
        "log_std": jnp.full((act_dim,), -1.0, jnp.float32),
        "v": jnp.zeros((obs_dim,), jnp.float32),
    }
    opt = optax.adam(3e-3)
    opt_state = opt.init(params)

    def log_prob(p, o, a):
        log_std = p["log_std"][None, :]
        z = (a - o @ p["w"]) / jnp.exp(log_std)
        return jnp.sum(-0.5 * z**2 - log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)

    def loss(p, o, a, logp_old, adv, ret, valid):
        ratio = jnp.exp(log_prob(p, o, a) - logp_old)
        surrogate = jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - clip, 1 + clip) * adv)
        value_err = (o @ p["v"] - ret) ** 2
        return -jnp.sum(valid * (surrogate - 0.5 * value_err)) / jnp.sum(valid)

    grad = jax.jit(jax.value_and_grad(loss))
    rng = np.random.default_rng(0)
    obs, _ = venv.reset(seed=1)
    reset_next = np.zeros(n, bool)  # NEXT_STEP: this env's next step is a reset, not a transition
    for _ in range(3):
        batch = {k: [] for k in ("o", "a", "logp", "r", "done", "valid", "val")}
        for _ in range(steps):
            o = jnp.asarray(obs)
            mean, std = np.asarray(o @ params["w"]), np.exp(np.asarray(params["log_std"]))
            a = (mean + std * rng.standard_normal(mean.shape)).astype(np.float32)
            nxt, r, term, trunc, _ = venv.step(np.clip(a, -1, 1))
            batch["o"].append(obs)
            batch["a"].append(a)
            batch["logp"].append(np.asarray(log_prob(params, o, jnp.asarray(a))))
            batch["r"].append(r)
            batch["done"].append(term | trunc)
            batch["valid"].append(~reset_next)
            batch["val"].append(np.asarray(o @ params["v"]))
            reset_next = term | trunc
            obs = nxt
        b = {k: np.asarray(v, np.float32) for k, v in batch.items()}
        adv, last = np.zeros((steps, n), np.float32), np.zeros(n, np.float32)
        next_val = np.asarray(jnp.asarray(obs) @ params["v"])
        for t in reversed(range(steps)):
            nv = next_val if t == steps - 1 else b["val"][t + 1]
            delta = b["r"][t] + gamma * nv * (1 - b["done"][t]) - b["val"][t]
            last = delta + gamma * lam * (1 - b["done"][t]) * last
            adv[t] = last * b["valid"][t]
        ret = adv + b["val"]
        adv = (adv - adv[b["valid"] > 0].mean()) / (adv[b["valid"] > 0].std() + 1e-8)
        args = [
            jnp.asarray(x.reshape(steps * n, *x.shape[2:])) for x in (b["o"], b["a"], b["logp"], adv, ret, b["valid"])
        ]
        assert 0 < float(args[-1].sum()) < steps * n  # some steps were resets and are masked out
        first, _ = grad(params, *args)
        for _ in range(10):
            value, g = grad(params, *args)
            assert np.isfinite(float(value)) and all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(g))
            updates, opt_state = opt.update(g, opt_state)
            params = optax.apply_updates(params, updates)
        assert float(grad(params, *args)[0]) < float(first)
