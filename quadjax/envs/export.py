"""A trained policy as one standalone C file: weights, the MLP, observation normalisation, the action mapping.

For a brax PPO policy trained on a :mod:`quadjax.envs` environment (the
``(normaliser, policy, value)`` parameters ``brax.io.model.save_params``
writes). The C file needs only ``<math.h>``; it holds

* ``static const float`` arrays: the observation mean and standard deviation
  of brax's running statistics, and each dense layer's kernel (row-major,
  inputs × outputs) and bias;
* ``quadjax_observation(pos_err, vel_err, rot, omega, prev_action, extra, obs)``:
  the environment's observations in its order (position and velocity minus
  the reference's, world frame, m and m/s; the body-to-world rotation matrix,
  row major; body rates, rad/s; the previous action; then the environment's
  extra entries, e.g. the figure-8's reference velocity);
* ``quadjax_policy(obs, action)``: normalise, the MLP (``activation`` between
  layers, none after the last), and the deterministic action: of brax's
  tanh-normal head ``tanh`` of the first ``action_size`` outputs, of its normal
  head (``distribution_type="normal"``) the outputs clipped to [-1, 1], as the
  environment clips them;
* the environment's action mapping: for ``action="rotor"``
  ``quadjax_action_to_command(action, command)``, each rotor's thrust
  ``(1 + a)·m g/4`` turned into its command by inverting the thrust law
  ``C_F u² + lin·u + const`` and clipped to ``[u_min, u_max]`` (PWM counts
  for PWM parameters); for ``action="ctbr"``
  ``quadjax_action_to_thrust_rates(action, &thrust, rates)``, collective
  thrust ``(1 + a₀)·m g`` in N and body-rate set-points ``a₁₋₃ · max_rate``
  in rad/s.

Everything is single precision, as on the Crazyflie's Cortex-M4: the exported
policy matches the JAX one to float32 rounding (tests/test_export.py compiles
it with the system C compiler and compares).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = [
    "ACTIVATIONS",
    "export_policy_c",
    "head_of",
    "policy_c_source",
    "policy_layers",
]

#: Activations brax's MLP can use and their C expressions of ``x``.
ACTIVATIONS = {
    "silu": "x / (1.0f + expf(-x))",
    "swish": "x / (1.0f + expf(-x))",
    "relu": "(x > 0.0f ? x : 0.0f)",
    "tanh": "tanhf(x)",
    "elu": "(x > 0.0f ? x : expf(x) - 1.0f)",
}


def policy_layers(policy_params: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(kernel (in, out), bias (out,)), ...]`` of a brax policy's dense layers, in order.

    Two layouts: brax's tanh-normal policy, an MLP (``{"params": {"hidden_0": ..., "hidden_K": ...}}``,
    the last layer giving mean and scale); and its normal policy (``distribution_type="normal"``),
    an MLP whose every layer is activated followed by the mean's dense layer and a standard-deviation
    parameter (``{"params": {"MLP_0": {"hidden_K": ...}, "Dense_0": ..., "std_logparam": ...}}``).

    Raises:
      ValueError: not the parameters of a brax MLP (no ``hidden_K`` layers, a kernel that does not chain).
    """
    tree = policy_params.get("params", policy_params) if isinstance(policy_params, Mapping) else None
    if not isinstance(tree, Mapping):
        raise ValueError(f"policy parameters: expected a dict of hidden_K layers, got {type(policy_params).__name__}")
    if _normal_head(tree):
        return policy_layers(tree["MLP_0"]) + policy_layers({"hidden_0": tree["Dense_0"]})
    names = sorted((k for k in tree if str(k).startswith("hidden_")), key=lambda k: int(str(k).split("_")[1]))
    if not names:
        raise ValueError(f"policy parameters: no hidden_K layers (found {sorted(map(str, tree))})")
    layers = []
    for name in names:
        kernel = np.asarray(tree[name]["kernel"], np.float64)
        bias = np.asarray(tree[name].get("bias", np.zeros(kernel.shape[1])), np.float64)
        if kernel.ndim != 2 or bias.shape != (kernel.shape[1],):
            raise ValueError(f"policy parameters: {name} has kernel {kernel.shape} and bias {bias.shape}")
        if layers and layers[-1][0].shape[1] != kernel.shape[0]:
            raise ValueError(
                f"policy parameters: {name} takes {kernel.shape[0]} inputs, the layer before gives "
                f"{layers[-1][0].shape[1]}"
            )
        layers.append((kernel, bias))
    return layers


def _normal_head(tree: Mapping) -> bool:
    """Whether policy parameters have the layout of brax's normal (not tanh-normal) policy."""
    return "MLP_0" in tree and "Dense_0" in tree


def head_of(policy_params: Any) -> str:
    """``"normal"`` or ``"tanh_normal"``: the head of a brax policy, from its parameters' layout
    (:func:`policy_layers`)."""
    tree = policy_params.get("params", policy_params) if isinstance(policy_params, Mapping) else {}
    return "normal" if isinstance(tree, Mapping) and _normal_head(tree) else "tanh_normal"


def _normaliser(stats: Any, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation of brax's running statistics (an object or a dict with ``mean``, ``std``)."""
    get = (lambda k: stats[k]) if isinstance(stats, Mapping) else (lambda k: getattr(stats, k))
    try:
        mean, std = np.asarray(get("mean"), np.float64), np.asarray(get("std"), np.float64)
    except (KeyError, AttributeError):
        raise ValueError("observation normaliser: expected brax running statistics with 'mean' and 'std'") from None
    if mean.shape != (size,) or std.shape != (size,):
        raise ValueError(f"observation normaliser: mean {mean.shape}, std {std.shape}; expected ({size},)")
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std > 0)):
        raise ValueError("observation normaliser: mean and std must be finite and std > 0")
    return mean, std


def _float(v: float) -> str:
    """A C float literal that reads back as the same float32 (9 significant digits, always with a point)."""
    text = f"{float(np.float32(v)):.9g}"
    return (text if any(c in text for c in ".e") else text + ".0") + "f"


def _array(name: str, values: np.ndarray) -> str:
    flat = np.asarray(values, np.float32).reshape(-1)
    if not np.all(np.isfinite(flat)):
        raise ValueError(f"{name}: non-finite values cannot be exported")
    body = ",\n  ".join(", ".join(_float(v) for v in flat[i : i + 6]) for i in range(0, flat.size, 6))
    return f"static const float {name}[{flat.size}] = {{\n  {body}\n}};\n"


def policy_c_source(
    ppo_params: Sequence[Any],
    env: Any,
    *,
    activation: str = "silu",
    deterministic_head: str | None = None,
) -> str:
    """The C source of the policy (see the module docstring); ``env`` the environment it was trained on.

    ``ppo_params``: brax PPO's ``(normaliser, policy, value)`` (the value network is not exported).
    ``deterministic_head``: ``"tanh_normal"`` (the action is ``tanh`` of the mean) or ``"normal"`` (the
    mean, clipped to [-1, 1] as the environment clips it); None: the head the parameters' layout shows.

    Raises:
      ValueError: parameters that are not a brax MLP policy of this environment's sizes, an unknown
        activation, or non-finite weights.
    """
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation = {activation!r}: expected one of {sorted(ACTIVATIONS)}")
    if deterministic_head is None and isinstance(ppo_params, Sequence) and len(ppo_params) >= 2:
        deterministic_head = head_of(ppo_params[1])
    if deterministic_head not in ("tanh_normal", "normal"):
        raise ValueError(f"deterministic_head = {deterministic_head!r}: expected 'tanh_normal' or 'normal'")
    if not isinstance(ppo_params, Sequence) or len(ppo_params) < 2:
        raise ValueError("ppo_params: expected brax PPO's (normaliser, policy, value) parameters")
    n_obs, n_act = int(env.observation_size), int(env.action_size)
    mean, std = _normaliser(ppo_params[0], n_obs)
    layers = policy_layers(ppo_params[1])
    if layers[0][0].shape[0] != n_obs:
        raise ValueError(f"policy: takes {layers[0][0].shape[0]} observations, the environment gives {n_obs}")
    if layers[-1][0].shape[1] < n_act:
        raise ValueError(f"policy: gives {layers[-1][0].shape[1]} outputs, the environment needs {n_act} actions")
    width = max(k.shape[1] for k, _ in layers)
    out = [
        "/* quadjax policy export: a brax PPO policy as standalone C (single precision, needs <math.h> and -lm).\n",
        f" * Environment: {type(env).__name__}, {n_obs} observations, {n_act} actions, action mode "
        f"{env.action_mode!r}.\n",
        f" * Network: {' -> '.join([str(n_obs)] + [str(k.shape[1]) for k, _ in layers])}, {activation} between layers,\n",
        f" * deterministic head: {deterministic_head} (action = "
        f"{'tanh(' if deterministic_head == 'tanh_normal' else 'clip to [-1, 1] of ('}first {n_act} outputs)). */\n",
        "#include <math.h>\n\n",
        f"#define QUADJAX_OBS_SIZE {n_obs}\n#define QUADJAX_ACTION_SIZE {n_act}\n\n",
        _array("QUADJAX_OBS_MEAN", mean),
        _array("QUADJAX_OBS_STD", std),
    ]
    for i, (k, b) in enumerate(layers):
        out.append(_array(f"QUADJAX_W{i}", k))
        out.append(_array(f"QUADJAX_B{i}", b))
    out.append(
        "\nstatic float quadjax_activation(float x) { return " + ACTIVATIONS[activation] + "; }\n\n"
        "/* out[j] = b[j] + sum_i in[i] * w[i * n_out + j] */\n"
        "static void quadjax_dense(const float *in, int n_in, const float *w, const float *b, int n_out, float *out,"
        " int activate) {\n"
        "  for (int j = 0; j < n_out; j++) {\n"
        "    float s = b[j];\n"
        "    for (int i = 0; i < n_in; i++) s += in[i] * w[i * n_out + j];\n"
        "    out[j] = activate ? quadjax_activation(s) : s;\n"
        "  }\n"
        "}\n\n"
        "/* The environment's observation: position and velocity minus the reference (world frame, m, m/s),\n"
        " * the body-to-world rotation matrix (row major), body rates (rad/s), the previous action, then the\n"
        f" * {n_obs - 22} extra entries of this environment (figure-8: the reference velocity, m/s; NULL if none). */\n"
        "void quadjax_observation(const float pos_err[3], const float vel_err[3], const float rot[9],\n"
        "                         const float omega[3], const float prev_action[4], const float *extra,\n"
        "                         float obs[QUADJAX_OBS_SIZE]) {\n"
        "  for (int i = 0; i < 3; i++) { obs[i] = pos_err[i]; obs[3 + i] = vel_err[i]; obs[15 + i] = omega[i]; }\n"
        "  for (int i = 0; i < 9; i++) obs[6 + i] = rot[i];\n"
        "  for (int i = 0; i < 4; i++) obs[18 + i] = prev_action[i];\n"
        "  for (int i = 22; i < QUADJAX_OBS_SIZE; i++) obs[i] = extra[i - 22];\n"
        "}\n\n"
        "/* The deterministic action in [-1, 1] for one observation. */\n"
        "void quadjax_policy(const float obs[QUADJAX_OBS_SIZE], float action[QUADJAX_ACTION_SIZE]) {\n"
        f"  float a[{max(width, n_obs)}], b[{max(width, n_obs)}];\n"
        "  for (int i = 0; i < QUADJAX_OBS_SIZE; i++) a[i] = (obs[i] - QUADJAX_OBS_MEAN[i]) / QUADJAX_OBS_STD[i];\n"
    )
    src, dst = "a", "b"
    for i, (k, _) in enumerate(layers):
        last = i == len(layers) - 1
        out.append(
            f"  quadjax_dense({src}, {k.shape[0]}, QUADJAX_W{i}, QUADJAX_B{i}, {k.shape[1]}, {dst}, {0 if last else 1});\n"
        )
        src, dst = dst, src
    head = "tanhf({0}[i])" if deterministic_head == "tanh_normal" else "fminf(1.0f, fmaxf(-1.0f, {0}[i]))"
    out.append(f"  for (int i = 0; i < QUADJAX_ACTION_SIZE; i++) action[i] = {head.format(src)};\n}}\n\n")
    out.append(_action_mapping(env))
    return "".join(out)


def _action_mapping(env: Any) -> str:
    p = env.nominal
    m, g = float(p.mass), float(p.gravity)
    if env.action_mode == "rotor":
        c, lin, const = float(p.thrust_coef), float(p.thrust_lin), float(p.thrust_const)
        lo, hi = float(p.u_min), float(p.u_max)
        hi_c = _float(hi) if math.isfinite(hi) else "INFINITY"
        return (
            f"/* Rotor commands ({p.command_unit}) for an action: thrust (1 + a) m g / 4 per rotor (m = {m:.6g} kg),\n"
            f" * the thrust law C_F u^2 + lin u + const inverted, clipped to [{lo:g}, {hi:g}]. */\n"
            "void quadjax_action_to_command(const float action[4], float command[4]) {\n"
            f"  const float c = {_float(c)}, lin = {_float(lin)}, k = {_float(const)};\n"
            "  for (int i = 0; i < 4; i++) {\n"
            "    float a = action[i] < -1.0f ? -1.0f : (action[i] > 1.0f ? 1.0f : action[i]);\n"
            f"    float force = (1.0f + a) * {_float(m * g / 4.0)};\n"
            "    float disc = lin * lin + 4.0f * c * (force - k);\n"
            "    float u = disc > 0.0f ? (sqrtf(disc) - lin) / (2.0f * c) : 0.0f;\n"
            f"    command[i] = u < {_float(lo)} ? {_float(lo)} : (u > {hi_c} ? {hi_c} : u);\n"
            "  }\n"
            "}\n"
        )
    rate = np.broadcast_to(np.asarray(env.max_rate, np.float64), (3,))
    return (
        f"/* Collective thrust (N, m = {m:.6g} kg) and body-rate set-points (rad/s) for an action. */\n"
        "void quadjax_action_to_thrust_rates(const float action[4], float *thrust, float rates[3]) {\n"
        f"  static const float max_rate[3] = {{{', '.join(_float(r) for r in rate)}}};\n"
        "  float a[4];\n"
        "  for (int i = 0; i < 4; i++) a[i] = action[i] < -1.0f ? -1.0f : (action[i] > 1.0f ? 1.0f : action[i]);\n"
        f"  *thrust = (1.0f + a[0]) * {_float(m * g)};\n"
        "  for (int i = 0; i < 3; i++) rates[i] = a[1 + i] * max_rate[i];\n"
        "}\n"
    )


def export_policy_c(path: str | Path, ppo_params: Sequence[Any], env: Any, **kwargs: Any) -> Path:
    """Write :func:`policy_c_source` to ``path`` (refuses to overwrite anything but a ``.c`` file)."""
    path = Path(path)
    if path.suffix != ".c":
        raise ValueError(f"export: {path} does not end in .c")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(policy_c_source(ppo_params, env, **kwargs))
    return path
