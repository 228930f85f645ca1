"""Stepping and rolling out: pure functions for one vehicle, plus batched helpers.

Single-vehicle functions take one vehicle's ``params``, ``state`` and
``command``; batch them with ``jax.vmap``::

    batched = jax.vmap(step, in_axes=(None, 0, 0, 0, None))   # per-vehicle params
    shared  = jax.vmap(step, in_axes=(None, None, 0, 0, None))  # shared params

:func:`simulate` does this (and the ``jit``) for you.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import re
import warnings
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

from quadjax import _components as C
from quadjax import _xla_cpu
from quadjax.model import STATE_TYPES, AnyState, Model
from quadjax.params import FIELD_SHAPES, Params, has_aero_moments, has_com_offset, validate_params
from quadjax.stepping import finish, plain_step, stepper

__all__ = [
    "GimbalLockError",
    "SimulationWarning",
    "constrain_vehicles",
    "rollout",
    "rollout_controlled",
    "shard_vehicles",
    "simulate",
    "specialize",
    "step",
    "vehicle_mesh",
]

Array = jax.Array


def _check_structure(model: Model, params: Params, state: AnyState, command: Array) -> None:
    expected = STATE_TYPES[model.formulation]
    if not isinstance(state, expected):
        raise TypeError(
            f"state is a {type(state).__name__}, but Model.formulation = {model.formulation!r} expects "
            f"{expected.__name__}; build it with quadjax.initial_state(model, params, ...)"
        )
    n = model.num_rotors
    if jnp.shape(command) != (n,):
        raise ValueError(
            f"command has shape {jnp.shape(command)}, expected ({n},) rotor commands for layout {model.layout.name!r}"
        )
    for field in dataclasses.fields(state):
        want = (n,) if field.name == "rotor" else ((4,) if field.name == "quat" else (3,))
        got = jnp.shape(getattr(state, field.name))
        if got != want:
            raise ValueError(
                f"state.{field.name} has shape {got}, expected {want} for one vehicle "
                "(vmap over a batch of states, or use quadjax.simulate)"
            )
    for name, shape in FIELD_SHAPES.items():
        if jnp.shape(getattr(params, name)) != shape:
            raise ValueError(
                f"params.{name} has shape {jnp.shape(getattr(params, name))}, expected {shape} for one vehicle "
                "(vmap over a batch of params, or use quadjax.simulate)"
            )
    if (
        model.thrust == "quadratic" or model.drag == "diagonal" or not model.aero_moments or not model.com_offset
    ) and _specializable(params):
        specialize(model, params)  # raises where params contradict the model


def step(
    model: Model,
    params: Params,
    state: AnyState,
    command: Array,
    dt: Any,
    *,
    ext_force: Optional[Array] = None,
    ext_torque: Optional[Array] = None,
) -> AnyState:
    """Advance one vehicle by ``dt`` seconds holding ``command``.

    Args:
      model: static model (layout, formulation, integrator, options).
      params: one vehicle's :class:`~quadjax.params.Params`.
      state: a state of ``model.formulation``.
      command: (n,) rotor commands in ``params.command_unit``; held over the
        step (zero-order hold). Not clipped: stay within ``[u_min, u_max]``.
      dt: step in seconds.
      ext_force: optional (3,) N disturbance force in the world frame.
      ext_torque: optional (3,) N m disturbance torque in the body frame.

    Returns:
      The state after ``dt``. Quaternions are renormalised after each step
      (Dorsey's notes §G).

    Raises:
      TypeError / ValueError: at trace time, for a state of the wrong
        formulation or arrays of the wrong shape.

    Vmapped over more than 128 vehicles with a multi-stage integrator (RK4,
    ...) on CPU (``Model(impl="auto")``, the default, or ``"xla_cpu"``), the
    step's arithmetic runs behind a conditional that XLA cannot see through
    (both branches the same step: :func:`quadjax._xla_cpu.fenced_step`),
    which makes it about 2.5x faster inside a loop; the results and
    derivatives are the same. ``Model(impl="plain")`` always runs the plain step.

    Linearising (``jax.vmap(jax.jacfwd(step))`` along a trajectory) is very
    slow on CPU through the packed output state; use
    :func:`quadjax.linearize.flat_step`, the same step on a flat vector, for that.
    """
    _check_structure(model, params, state, command)
    command = jnp.asarray(command, dtype=state.rotor.dtype)
    if _xla_cpu.fences(model):
        return _xla_cpu.fenced_step(model, params, state, command, dt, ext_force, ext_torque)
    return plain_step(model, params, state, command, dt, ext_force, ext_torque)


def rollout(
    model: Model,
    params: Params,
    state: AnyState,
    commands: Array,
    dt: Any,
    *,
    num_steps: Optional[int] = None,
    trajectory: bool = True,
    checkpoint: bool = False,
    unroll: int = 1,
    ext_force: Optional[Array] = None,
    ext_torque: Optional[Array] = None,
    loop_stages: bool = False,
) -> AnyState:
    """Simulate one vehicle over a command sequence with ``lax.scan``.

    Args:
      commands: (T, n) commands, one per step; or, with ``num_steps``, one (n,)
        command held for ``num_steps`` steps.
      trajectory: return every state (leading axis T, the state *after* each
        step) or only the final state.
      checkpoint: wrap the step in ``jax.checkpoint`` (recompute instead of
        store in reverse mode; for long horizons).
      unroll: passed to ``lax.scan``. On CPU, 2 makes forward-only batched
        Euler rollouts (``trajectory=False``) about 12 % faster, but slows
        reverse-mode gradients and RK4; 1 (the default) is the safe choice.
        (:func:`simulate` with held commands runs two steps per iteration
        its own way, faster still, with ``unroll=1`` only.)
      ext_force: optional (3,) N constant force in the world frame.
      ext_torque: optional (3,) N m constant torque in the body frame (a
        centre-of-mass offset or rotor imbalance, for instance).
      loop_stages: run a midpoint, Heun or RK4 step's stages in an inner loop
        (:func:`quadjax.integrators.explicit_rk_scan`): the compiled program
        holds the dynamics once instead of once per stage and compiles
        faster, with the same arithmetic to rounding, but runs slower (a
        forward RK4 rollout on 2 CPU cores: 2.1 times at one vehicle, 2.9 at
        64, 1.3 at 1024). For programs compiled often and run little, such as
        system identification's Jacobians (their compilation 20-50 % shorter,
        ``benchmarks/identify.py``).

    The loop carries the state as scalar components (one contiguous array per
    component once vmapped), which is what makes batched rollouts fast.
    """
    commands = jnp.asarray(commands, dtype=state.rotor.dtype)
    n = model.num_rotors
    if num_steps is not None and (isinstance(num_steps, bool) or int(num_steps) != num_steps or num_steps < 1):
        raise ValueError(f"rollout: num_steps = {num_steps!r}: expected a positive whole number")
    if num_steps is not None:
        if commands.shape != (n,):
            raise ValueError(f"with num_steps, commands must be one ({n},) command, got shape {commands.shape}")
        _check_structure(model, params, state, commands)
    else:
        if commands.ndim != 2 or commands.shape[1] != n:
            raise ValueError(f"commands has shape {commands.shape}, expected (T, {n})")
        if commands.shape[0] < 1:
            raise ValueError(f"commands has shape {commands.shape}: no time steps (T = 0)")
        _check_structure(model, params, state, commands[0])
    one = stepper(model, params, dt, ext_force, ext_torque, loop_stages)
    if checkpoint:
        one = jax.checkpoint(one)
    held = C.unpack(commands) if num_steps is not None else None

    def body(s, u):
        s = one(s, held if u is None else u)
        return s, (s if trajectory else None)

    xs = None if num_steps is not None else C.unpack(commands)
    final, traj = jax.lax.scan(body, C.unpack_tree(state), xs, length=num_steps, unroll=unroll)
    # Components are stacked over time inside the loop and packed once here.
    return finish(traj, stack=True) if trajectory else finish(final)


def rollout_controlled(
    model: Model,
    params: Params,
    state: AnyState,
    controller: Any,
    setpoint: Any,
    dt: Any,
    num_steps: int,
    *,
    controller_params: Optional[Params] = None,
    controller_state: Any = None,
    trajectory: bool = True,
    record_every: int = 1,
    checkpoint: bool = False,
) -> tuple[AnyState, Array, Any]:
    """Closed-loop rollout: at each step ``controller.update`` picks the command.

    Args:
      controller: an ``(init, update)`` pair such as
        :func:`quadjax.control.cascaded_pid`.
      setpoint: the controller's set-point (held constant).
      num_steps: number of steps; a multiple of ``record_every``.
      controller_params: the parameters the controller believes in (defaults
        to the true ``params``; pass nominal values to study mismatch).
      controller_state: initial controller state (defaults to ``init``).
      trajectory: return states and commands over time, or only the last.
      record_every: with ``trajectory``, keep every k-th step (the state after
        steps k, 2k, ... and the command that produced it).
      checkpoint: rematerialise each step in reverse mode.

    Returns:
      ``(states, commands, controller_state)``; states and commands have a
      leading time axis of ``num_steps // record_every`` when ``trajectory``
      is true, otherwise they are the final state and the last command.

    Each step is :func:`step`, so vmapped over more than 128 vehicles with a
    multi-stage integrator on CPU it takes the faster batched form.
    """
    if isinstance(num_steps, bool) or int(num_steps) != num_steps or num_steps < 1:
        raise ValueError(f"rollout_controlled: num_steps = {num_steps!r}: expected a positive whole number")
    if isinstance(record_every, bool) or int(record_every) != record_every or record_every < 1:
        raise ValueError(f"rollout_controlled: record_every = {record_every!r}: expected a positive whole number")
    if num_steps % record_every:
        raise ValueError(f"num_steps = {num_steps} is not a multiple of record_every = {record_every}")
    cparams = params if controller_params is None else controller_params
    cstate = controller.init(cparams) if controller_state is None else controller_state

    def one(carry, _):
        s, cs, _u = carry
        u, cs = controller.update(cs, s, setpoint, cparams, dt)
        s = step(model, params, s, u, dt)
        return (s, cs, u), None

    if checkpoint:
        one = jax.checkpoint(one)

    def chunk(carry, _):
        carry, _ = jax.lax.scan(one, carry, None, length=record_every)
        return carry, ((carry[0], carry[2]) if trajectory else None)

    u0 = jnp.zeros((model.num_rotors,), state.rotor.dtype)
    (final, cstate, last_u), out = jax.lax.scan(chunk, (state, cstate, u0), None, length=num_steps // record_every)
    if trajectory:
        return out[0], out[1], cstate
    return final, last_u, cstate


_SIMULATE_STATIC = ("model", "num_steps", "trajectory", "checkpoint", "unroll", "mesh", "expand_params", "paired")


def simulate(
    model: Model,
    params: Params,
    states: AnyState,
    commands: Array,
    dt: Any,
    *,
    num_steps: Optional[int] = None,
    trajectory: bool = True,
    checkpoint: bool = False,
    unroll: int = 1,
    mesh: Optional[jax.sharding.Mesh] = None,
    compiler_options: Optional[dict[str, Any]] = None,
    check: bool = True,
) -> AnyState:
    """Jitted :func:`rollout` of N vehicles at once.

    ``states`` has a leading vehicle axis N. ``params`` is either one vehicle's
    parameters (shared) or a batch with leading axis N (one per vehicle).
    ``commands`` is (N, T, n), or (N, n) with ``num_steps``. Trajectories come
    back as (N, T, ...).

    With ``mesh`` (one axis, e.g. :func:`vehicle_mesh`), the vehicle axis of
    the inputs and outputs is sharded over its devices: each device simulates
    N / devices vehicles; the result equals the unsharded run. N must be
    divisible by the number of devices. (Inputs already placed with
    :func:`shard_vehicles` need no ``mesh``: the compiler follows them.)

    ``compiler_options``: XLA options for this compilation. None (the
    default) uses :func:`quadjax.compiler_options` for ``model``
    (on CPU: the emitter that is fastest for the integrator, 512-bit vectors
    on AVX-512; nothing elsewhere); ``{}`` compiles with XLA's defaults.
    Inside a transformation (a user's own ``jax.jit``, ``grad``, ``vmap``)
    the outer compilation decides and no options are passed (JAX takes them
    at the top level only).

    Exact zeros in concrete parameters (at the top level, not inside a
    transformation) are used to read fewer arrays per step, with the same
    results: ``thrust_const`` and ``thrust_lin`` all zero (the presets) drop
    the two thrust terms, and a drag matrix with no off-diagonal entries
    takes the ``Model(drag="diagonal")`` path. ``Model(drag="diagonal")``
    with non-zero off-diagonal drag raises here, as it would otherwise
    ignore them.

    ``check`` (at the top level, concrete inputs): before compiling, the
    parameters are validated (:func:`~quadjax.params.validate_params`: a
    zero mass or a NaN C_F in one vehicle of a fleet is named), ``dt`` must
    be a positive finite step, ``num_steps`` a positive count, the commands
    (N, T, n) with T >= 1 or (N, n) with ``num_steps``, held commands and
    initial states finite; a ``ValueError`` says which. Afterwards a final
    state that is not finite gives a :class:`SimulationWarning` naming the
    first such vehicle and the cause (non-finite commands, or a divergence).
    Command sequences are not scanned beforehand: that would cost as much
    as reading them in the simulation. Inside a transformation nothing is
    checked (the values are not known).

    Raises:
      ValueError: see ``check``, and the contradictions of :func:`specialize`.
    """
    top = _top_level()
    if check and top:
        _check_simulate_inputs(model, params, states, commands, dt, num_steps)
    if compiler_options is None:
        platform = mesh.devices.flat[0].platform if mesh is not None else None
        compiler_options = _xla_cpu.compiler_options(model, platform)
    # The CPU code generation's two loop decisions (quadjax._xla_cpu says why): shared parameters
    # broadcast to the fleet, and held commands two steps per loop iteration.
    expand = _xla_cpu.classic_emitters(compiler_options)
    paired = _xla_cpu.pairs_steps(compiler_options, _vehicles_per_device(states, mesh))
    if top:
        model = specialize(model, params)
    fn = _simulate_jit(tuple(sorted(compiler_options.items())) if top else ())
    with _explained_runtime_errors():
        out = fn(
            model,
            params,
            states,
            commands,
            dt,
            num_steps=num_steps,
            trajectory=trajectory,
            checkpoint=checkpoint,
            unroll=unroll,
            mesh=mesh,
            expand_params=expand,
            paired=paired,
        )
        if check and top:
            _check_simulate_result(out, commands, trajectory)
    return out


class SimulationWarning(RuntimeWarning):
    """A simulation that ended with states that are not finite."""


class GimbalLockError(ValueError):
    """The Euler formulation reached gimbal lock (pitch within ``Model.gimbal_tol`` of ±90°)."""


@contextlib.contextmanager
def _explained_runtime_errors():
    """A check raised inside the compiled program (``equinox.error_if``: gimbal lock) becomes its own
    sentence, not a runtime dump."""
    try:
        yield
    except jax.errors.JaxRuntimeError as e:
        found = re.search(r"(Euler formulation: [^\n]*)", str(e))
        if found is None:
            raise
        raise GimbalLockError(found.group(1)) from None


def _check_simulate_inputs(model: Model, params: Params, states: Any, commands: Any, dt: Any, num_steps: Any) -> None:
    validate_params(params)
    dt_np = np.asarray(dt)
    if dt_np.ndim != 0 or not np.isfinite(dt_np) or not dt_np > 0:
        raise ValueError(f"simulate: dt = {dt!r}: expected one positive, finite step in seconds")
    c = np.shape(commands)
    n = model.num_rotors
    if len(c) not in (2, 3) or c[-1] != n:
        raise ValueError(f"simulate: commands have shape {c}; expected (N, T, {n}) or (N, {n}) with num_steps")
    if len(c) == 3 and c[1] < 1:
        raise ValueError(f"simulate: commands have shape {c}: no time steps (T = 0)")
    if len(c) == 2:
        if num_steps is None:
            raise ValueError(f"simulate: commands of shape {c} are held; give num_steps")
        bad = ~np.isfinite(np.asarray(commands)).all(axis=-1)
        if bad.any():
            raise ValueError(
                f"simulate: the held commands of {int(bad.sum())} vehicle(s) are not finite "
                f"(first: vehicle {int(np.argmax(bad))})"
            )
    if num_steps is not None and (int(num_steps) != num_steps or num_steps < 1):
        raise ValueError(f"simulate: num_steps = {num_steps!r}: expected a positive whole number")
    lead = {np.shape(x)[0] for x in jax.tree.leaves(states) if np.ndim(x)}
    if len(lead) != 1 or lead != {c[0]}:
        raise ValueError(
            f"simulate: states have leading axes {sorted(lead)} but commands {c[0]} vehicles; "
            f"expected one vehicle axis N for both"
        )
    for f in dataclasses.fields(states):
        x = getattr(states, f.name)
        if x is None:
            continue
        bad = ~np.isfinite(np.asarray(x)).reshape(c[0], -1).all(axis=-1)
        if bad.any():
            raise ValueError(
                f"simulate: states.{f.name} of {int(bad.sum())} vehicle(s) is not finite (first: vehicle "
                f"{int(np.argmax(bad))})"
            )


def _check_simulate_result(out: Any, commands: Any, trajectory: bool) -> None:
    last = [x[:, -1] if trajectory else x for x in jax.tree.leaves(out)]
    fine = np.asarray(jnp.stack([jnp.isfinite(x).reshape(x.shape[0], -1).all(axis=-1) for x in last]).all(axis=0))
    if fine.all():
        return
    k = int(np.argmax(~fine))
    cmd_ok = np.isfinite(np.asarray(commands[k])).all()
    cause = (
        "its commands contain NaN or inf"
        if not cmd_ok
        else "it diverged (a step dt too large for the integrator, or commands or parameters that drive it away)"
    )
    warnings.warn(
        f"simulate: {int((~fine).sum())} of {fine.size} vehicles end with states that are not finite; "
        f"vehicle {k}: {cause}",
        SimulationWarning,
        stacklevel=3,
    )


def _show(a: Any) -> str:
    return np.array2string(np.asarray(a), precision=4)


def specialize(model: Model, params: Params) -> Model:
    """``model`` with the cheaper thrust and drag paths that concrete ``params`` allow.

    ``thrust="quadratic"`` where every ``thrust_const`` and ``thrust_lin`` is
    exactly zero, ``drag="diagonal"`` where ``drag`` has no off-diagonal
    entry: the same results from fewer arrays per step (Euler and RK4 about
    15 % faster at N = 4096 on CPU). :func:`simulate` applies it at the top
    level; call it yourself when you ``jax.jit`` a :func:`rollout` or
    :func:`simulate`, whose traced parameters hide their values.

    The terms a specialised model leaves out get no gradient: keep
    ``Model(thrust="polynomial")`` / ``drag=True`` to differentiate or fit
    ``thrust_const``, ``thrust_lin`` or off-diagonal drag starting from zero.

    Raises:
      ValueError: where ``params`` contradict ``model``: non-zero
        ``thrust_const``/``thrust_lin`` with ``Model(thrust="quadratic")``,
        off-diagonal drag with ``Model(drag="diagonal")``, non-zero
        ``rate_damping``/``velocity_moment`` without ``Model(aero_moments=True)``,
        a non-zero ``com_offset`` without ``Model(com_offset=True)``.
    """
    if not _specializable(params):
        raise TypeError("specialize needs concrete parameters (call it outside jit/grad/vmap)")
    if not model.aero_moments and has_aero_moments(params):
        name = "rate_damping" if np.asarray(params.rate_damping).any() else "velocity_moment"
        vals = np.asarray(getattr(params, name))
        raise ValueError(
            f"params.{name} is non-zero (up to {np.abs(vals).max():.3g}) but Model(aero_moments=False) "
            f"leaves the aerodynamic moments out; use Model(aero_moments=True)"
        )
    if not model.com_offset and has_com_offset(params):
        raise ValueError(
            f"params.com_offset = {_show(params.com_offset)} m is non-zero but Model(com_offset=False) "
            f"leaves it out; use Model(com_offset=True)"
        )
    const, lin, drag = (np.asarray(x) for x in (params.thrust_const, params.thrust_lin, params.drag))
    quadratic = not const.any() and not lin.any()
    if model.thrust == "quadratic" and not quadratic:
        name, vals = ("thrust_const", const) if const.any() else ("thrust_lin", lin)
        raise ValueError(
            f"Model(thrust='quadratic') leaves out thrust_const and thrust_lin, but params.{name} is non-zero "
            f"(up to {np.abs(vals).max():.3g}); use Model(thrust='polynomial')"
        )
    if quadratic:
        model = model.replace(thrust="quadratic")
    if model.drag and drag.shape[-2:] == (3, 3):
        off = drag[..., ~np.eye(3, dtype=bool)]
        if model.drag == "diagonal" and off.any():
            raise ValueError(
                f"Model(drag='diagonal') uses only the diagonal of params.drag, but it has off-diagonal entries up to "
                f"{np.abs(off).max():.3g} N s/m; use Model(drag=True) for a full drag matrix"
            )
        if model.drag is True and not off.any():
            model = model.replace(drag="diagonal")
    return model


def _vehicles_per_device(states: Any, mesh: Optional[jax.sharding.Mesh]) -> int:
    """How many of the vehicles in ``states`` one device simulates.

    From ``mesh`` or the arrays' sharding; for traced states (inside a user's
    jit, which may shard them over every device) N / the number of devices.
    """
    leaf = jax.tree.leaves(states)[0]
    n = jnp.shape(leaf)[0] if jnp.ndim(leaf) else 1
    if mesh is not None:
        return n // max(mesh.size, 1)
    if isinstance(leaf, jax.core.Tracer):
        return n // jax.device_count()
    try:
        return leaf.sharding.shard_shape(leaf.shape)[0]
    except Exception:  # a sharding without a shard shape
        return n


def _specializable(params: Params) -> bool:
    """Whether the fields :func:`specialize` reads are concrete (not traced)."""
    return not any(
        isinstance(x, jax.core.Tracer)
        for x in (
            params.thrust_const,
            params.thrust_lin,
            params.drag,
            params.rate_damping,
            params.velocity_moment,
            params.com_offset,
        )
    )


def _top_level() -> bool:
    """True outside any JAX trace (where ``jax.jit`` accepts ``compiler_options``)."""
    try:
        from jax._src import core

        return bool(core.trace_state_clean())
    except Exception:  # pragma: no cover - private API moved: compile without options
        return False


@functools.lru_cache(maxsize=None)
def _simulate_jit(options: tuple) -> Any:
    return jax.jit(_simulate, static_argnames=_SIMULATE_STATIC, compiler_options=dict(options) or None)


def _simulate(
    model,
    params,
    states,
    commands,
    dt,
    *,
    num_steps,
    trajectory,
    checkpoint,
    unroll,
    mesh,
    expand_params=False,
    paired=False,
):
    params_axis = 0 if jnp.ndim(params.mass) == 1 else None
    if params_axis is None and expand_params:
        n = jax.tree.leaves(states)[0].shape[0]
        params = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), params)
        params_axis = 0
    if mesh is not None:
        states, commands = constrain_vehicles((states, commands), mesh)
        if params_axis == 0:
            params = constrain_vehicles(params, mesh)
    if paired and num_steps is not None and not trajectory and not checkpoint and unroll == 1:
        fn = functools.partial(_rollout_in_pairs, num_steps=num_steps)
    else:
        fn = functools.partial(
            rollout, num_steps=num_steps, trajectory=trajectory, checkpoint=checkpoint, unroll=unroll
        )
    out = jax.vmap(fn, in_axes=(None, params_axis, 0, 0, None))(model, params, states, commands, dt)
    return out if mesh is None else constrain_vehicles(out, mesh)


def _rollout_in_pairs(model: Model, params: Params, state: AnyState, command: Array, dt: Any, *, num_steps: int):
    """:func:`rollout` of a held command to its final state with :func:`quadjax._xla_cpu.paired_loop`."""
    command = jnp.asarray(command, dtype=state.rotor.dtype)
    _check_structure(model, params, state, command)
    out = _xla_cpu.paired_loop(model, num_steps, params, C.unpack_tree(state), C.unpack(command), dt, None, None)
    return finish(out)


def _shard_leading_axis(tree: Any, mesh: jax.sharding.Mesh, axis: str | None, place: Any) -> Any:
    """``place(x, sharding)`` every leaf: leading axis split over ``mesh``'s ``axis``, scalars replicated."""
    from jax.sharding import NamedSharding, PartitionSpec

    axis = axis or mesh.axis_names[0]
    size = mesh.shape[axis]

    def one(x):
        if jnp.ndim(x) == 0:
            return place(x, NamedSharding(mesh, PartitionSpec()))
        if x.shape[0] % size:
            raise ValueError(
                f"leading (vehicle) axis {x.shape[0]} is not divisible by mesh axis {axis!r} of size {size}"
            )
        return place(x, NamedSharding(mesh, PartitionSpec(axis)))

    return jax.tree.map(one, tree)


def constrain_vehicles(tree: Any, mesh: jax.sharding.Mesh, axis: str | None = None) -> Any:
    """Inside jit: shard every leaf's leading axis over ``mesh`` (scalars replicated)."""
    return _shard_leading_axis(tree, mesh, axis, jax.lax.with_sharding_constraint)


def vehicle_mesh(devices: Any = None, axis: str = "vehicles") -> jax.sharding.Mesh:
    """A one-dimensional mesh over ``devices`` (default: all) for the vehicle axis.

    Its axis type is ``Auto``: the compiler propagates the sharding through
    the rollout (and through a controller's own ops) by itself.
    """
    from jax.sharding import AxisType

    devices = list(jax.devices() if devices is None else devices)
    return jax.make_mesh((len(devices),), (axis,), axis_types=(AxisType.Auto,), devices=devices)


def shard_vehicles(tree: Any, mesh: jax.sharding.Mesh, axis: str | None = None) -> Any:
    """Place a batch (leading vehicle axis) on ``mesh``, split along ``axis``.

    Every array leaf with a leading axis is sharded over the mesh axis (the
    first one by default); scalars are replicated. Build the mesh with
    :func:`vehicle_mesh`. :func:`simulate` and any
    ``jit(vmap(...))`` then run each device on its own share of the fleet;
    results equal the unsharded run.

    Across processes (after :func:`quadjax.distributed.initialize`, the mesh over every process's devices),
    each process passes the same whole fleet and keeps only the vehicles of its own devices
    (:func:`jax.make_array_from_callback`); :func:`quadjax.distributed.local_part` reads them back.
    """
    if not mesh.is_multi_process:
        return _shard_leading_axis(jax.tree.map(jnp.asarray, tree), mesh, axis, jax.device_put)

    def place(x, sharding):
        host = np.asarray(x)
        return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])

    return _shard_leading_axis(tree, mesh, axis, place)
