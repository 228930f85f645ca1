"""A brax PPO policy exported to C: compiled with the system C compiler, it matches the JAX policy.

Needs brax (the rl extra: ``make test`` runs this file in .venv-rl) and a C compiler (``cc``).
"""

import shutil
import subprocess

import numpy as np
import pytest

pytest.importorskip("brax", reason="brax is in the rl extra; `make test` runs this file in .venv-rl")
CC = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler (cc, gcc or clang) on PATH")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from brax.training.acme import running_statistics, specs  # noqa: E402
from brax.training.agents.ppo import networks as ppo_networks  # noqa: E402

from quadjax import envs as qenvs  # noqa: E402
from quadjax.envs.export import export_policy_c, head_of, policy_c_source  # noqa: E402
from quadjax.params import thrust_to_command  # noqa: E402

HARNESS = r"""
#include <stdio.h>
#include <stdlib.h>
#include "policy.c"
int main(int argc, char **argv) {
  int n = atoi(argv[1]);
  FILE *in = fopen(argv[2], "rb"), *out = fopen(argv[3], "wb");
  float obs[QUADJAX_OBS_SIZE], act[QUADJAX_ACTION_SIZE], mapped[4];
  for (int k = 0; k < n; k++) {
    if (fread(obs, sizeof(float), QUADJAX_OBS_SIZE, in) != QUADJAX_OBS_SIZE) return 2;
    quadjax_policy(obs, act);
#ifdef RATES
    quadjax_action_to_thrust_rates(act, &mapped[0], &mapped[1]);
#else
    quadjax_action_to_command(act, mapped);
#endif
    fwrite(act, sizeof(float), QUADJAX_ACTION_SIZE, out);
    fwrite(mapped, sizeof(float), 4, out);
  }
  fclose(in); fclose(out);
  return 0;
}
"""


def _policy(env, seed, **network):
    """A randomly initialised policy with non-trivial observation statistics, and its JAX inference function."""
    nets = ppo_networks.make_ppo_networks(
        env.observation_size,
        env.action_size,
        preprocess_observations_fn=running_statistics.normalize,
        policy_hidden_layer_sizes=(64, 64),
        value_hidden_layer_sizes=(32,),
        **network,
    )
    k_pol, k_val, k_obs = jax.random.split(jax.random.PRNGKey(seed), 3)
    norm = running_statistics.init_state(specs.Array((env.observation_size,), jnp.dtype("float32")))
    spread = jnp.linspace(0.1, 3.0, env.observation_size)[None, :]
    batch = 0.5 + 2.0 * jax.random.normal(k_obs, (256, env.observation_size)) * spread
    with jax.numpy_rank_promotion("allow"):  # brax broadcasts its statistics against the batch
        norm = running_statistics.update(norm, batch)
    params = (norm, nets.policy_network.init(k_pol), nets.value_network.init(k_val))
    return params, ppo_networks.make_inference_fn(nets)(params, deterministic=True)


def _run_c(tmp_path, src, obs, rates=False):
    (tmp_path / "policy.c").write_text(src)
    (tmp_path / "main.c").write_text(HARNESS)
    exe = tmp_path / "harness"
    flags = ["-DRATES"] if rates else []
    subprocess.run([CC, "-O2", "-std=c99", *flags, "-o", str(exe), str(tmp_path / "main.c"), "-lm"], check=True)
    np.asarray(obs, np.float32).tofile(tmp_path / "obs.bin")
    subprocess.run([str(exe), str(len(obs)), str(tmp_path / "obs.bin"), str(tmp_path / "out.bin")], check=True)
    out = np.fromfile(tmp_path / "out.bin", np.float32).reshape(len(obs), -1)
    return out[:, :4], out[:, 4:]


@pytest.mark.parametrize("task", ["hover", "figure8"])
def test_exported_policy_matches_jax(tmp_path, task):
    env = qenvs.Hover() if task == "hover" else qenvs.Figure8()
    params, infer = _policy(env, seed=3)
    path = export_policy_c(tmp_path / "export" / "policy.c", params, env)
    obs = np.random.default_rng(0).normal(0.0, 1.5, (300, env.observation_size)).astype(np.float32)
    act_c, cmd_c = _run_c(tmp_path, path.read_text(), obs)
    act_jax = np.asarray(jax.vmap(lambda o: infer(o, jax.random.PRNGKey(0))[0])(jnp.asarray(obs)))
    assert np.max(np.abs(act_c - act_jax)) <= 1e-5
    assert np.abs(act_jax).max() > 0.3  # the policy's outputs are not all near 0 (the test would prove little)
    # The action mapping: each rotor's thrust (1 + a) m g / 4 through the inverse thrust law, as the env does.
    p = env.nominal
    force = (1.0 + jnp.clip(jnp.asarray(act_jax, jnp.float64), -1, 1)) * (p.mass * p.gravity / 4.0)
    cmd = np.asarray(jnp.clip(thrust_to_command(p, force), p.u_min, p.u_max))
    # float32 against float64 at up to 1e-5 difference in the action: the command to 2e-5 of its scale.
    np.testing.assert_allclose(cmd_c, cmd, rtol=2e-5, atol=2e-5 * float(p.u_max if np.isfinite(p.u_max) else cmd.max()))


def test_exported_normal_head_policy_matches_jax(tmp_path):
    # brax's normal head (the training example's network): the action is the mean, clipped to [-1, 1] as the env does.
    env = qenvs.Hover()
    params, infer = _policy(env, seed=6, distribution_type="normal", noise_std_type="log", init_noise_std=0.2)
    assert head_of(params[1]) == "normal" and head_of(_policy(env, seed=6)[0][1]) == "tanh_normal"
    src = policy_c_source(params, env)
    assert "deterministic head: normal" in src
    obs = np.random.default_rng(2).normal(0.0, 3.0, (300, env.observation_size)).astype(np.float32)
    act_c, _ = _run_c(tmp_path, src, obs)
    act_jax = np.asarray(jax.vmap(lambda o: infer(o, jax.random.PRNGKey(0))[0])(jnp.asarray(obs)))
    assert np.abs(act_jax).max() > 1.0  # some means outside [-1, 1]: the clip is exercised
    assert np.max(np.abs(act_c - np.clip(act_jax, -1.0, 1.0))) <= 1e-5


def test_exported_thrust_and_rates_mapping(tmp_path):
    env = qenvs.Hover(action="ctbr")
    params, infer = _policy(env, seed=4)
    obs = np.random.default_rng(1).normal(0.0, 1.5, (100, env.observation_size)).astype(np.float32)
    act_c, mapped = _run_c(tmp_path, policy_c_source(params, env), obs, rates=True)
    act_jax = np.asarray(jax.vmap(lambda o: infer(o, jax.random.PRNGKey(0))[0])(jnp.asarray(obs)))
    assert np.max(np.abs(act_c - act_jax)) <= 1e-5
    p = env.nominal
    weight = float(p.mass * p.gravity)
    np.testing.assert_allclose(mapped[:, 0], (1.0 + act_jax[:, 0]) * weight, rtol=1e-5, atol=1e-5 * weight)
    # The actions agree to 1e-5 (float32 against float64): the rates to 1e-5 times the largest rate.
    rate = np.asarray(env.max_rate)
    np.testing.assert_allclose(mapped[:, 1:], act_jax[:, 1:] * rate, rtol=1e-5, atol=1e-5 * rate.max())


def test_export_refuses_what_it_cannot_export(tmp_path):
    env = qenvs.Hover()
    params, _ = _policy(env, seed=5)
    with pytest.raises(ValueError, match=r"activation = 'gelu': expected one of"):
        policy_c_source(params, env, activation="gelu")
    with pytest.raises(ValueError, match=r"observation normaliser: mean \(25,\), std \(25,\); expected \(22,\)"):
        policy_c_source(_policy(qenvs.Figure8(), seed=5)[0], env)
    with pytest.raises(ValueError, match=r"does not end in .c"):
        export_policy_c(tmp_path / "policy.txt", params, env)
    with pytest.raises(ValueError, match=r"no hidden_K layers"):
        policy_c_source((params[0], {"params": {"dense": {}}}, None), env)
