"""``quadjax simulate``'s checks: the memory a recorded fleet needs, and what went wrong when a run fails."""

from __future__ import annotations

import numpy as np

__all__ = ["available_memory", "divergence_cause", "fleet_failure", "trajectory_bytes"]


def trajectory_bytes(num: int, samples: int, itemsize: int) -> int:
    """Memory for the recorded fleet: 17 state and 4 command values per sample, about three copies
    (the device result, the host arrays, the quaternion view for the report)."""
    return 3 * num * samples * 21 * itemsize


def available_memory() -> int | None:
    """Bytes of memory available now (Linux ``MemAvailable``), or None where it cannot be read."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def fleet_failure(args, qj, model, nominal, target, sp, traj, err, t, dtype, open_loop=False) -> str | None:
    """A sentence saying what went wrong with a fleet run (None when nothing did): a state that is not
    finite (when, how many vehicles, the likely cause) or, in closed loop, a fleet that did not reach
    the set-point within ``--tolerance``."""
    leaves = [np.asarray(x) for x in (traj.pos, traj.vel, traj.quat, traj.omega)]
    bad = np.zeros(err.shape, bool)
    for x in leaves:
        bad |= ~np.isfinite(x).reshape(err.shape + (-1,)).all(axis=-1)
    if bad.any():
        first = int(np.argmax(bad.any(axis=0)))
        cause = divergence_cause(args, qj, model, nominal, target, sp, dtype)
        return (
            f"the simulation diverged: {int(bad.any(axis=1).sum())} of {err.shape[0]} vehicles have a state "
            f"that is not finite, the first at t = {t[first]:.4g} s; {cause}"
        )
    if args.open_loop or open_loop:
        return None
    median = float(np.median(err[:, -1]))
    if median > args.tolerance:
        beyond = int((err[:, -1] > args.tolerance).sum())
        cause = divergence_cause(args, qj, model, nominal, target, sp, dtype)
        return (
            f"the fleet did not reach the set-point: median final distance {median:.3g} m > --tolerance "
            f"{args.tolerance:g} m after {args.duration:g} s ({beyond} of {err.shape[0]} vehicles beyond it); {cause}"
        )
    return None


def divergence_cause(args, qj, model, nominal, target, sp, dtype) -> str:
    """The likely cause of a failed closed-loop run: a step above the largest stable one (probed on the
    nominal vehicle over 0.4 s, one compilation for every candidate step), else the flight itself."""
    import jax
    import jax.numpy as jnp

    controller = qj.cascaded_pid(model)
    s0 = qj.initial_state(model, nominal, pos=tuple(sp + 0.1), euler=(0.1, -0.1, 0.1), dtype=dtype)
    candidates = args.dt * 0.5 ** np.arange(0, 12)

    def settles(dt):
        steps = 200
        final, _, _ = qj.rollout_controlled(
            model, nominal, s0, controller, target, dt, steps, trajectory=False, controller_params=nominal
        )
        fine = jnp.all(jnp.isfinite(final.pos)) & jnp.all(jnp.isfinite(final.omega))
        return (
            fine & (jnp.linalg.norm(final.omega) < 20.0) & (jnp.linalg.norm(final.pos - jnp.asarray(sp, dtype)) < 1.0)
        )

    ok = np.asarray(jax.jit(jax.vmap(settles))(jnp.asarray(candidates, dtype)))
    if ok[0]:
        if args.open_loop:
            return "the commands or parameters drive it there (open loop)"
        return (
            "the nominal vehicle is stable at this step, so the fleet's spread is the likely cause: fly longer "
            "(--duration) or start closer (--spread, --tilt, --param-spread)"
        )
    stable = candidates[np.argmax(ok)] if ok.any() else None
    if stable is None:
        return f"--dt {args.dt:g} s and every step down to {candidates[-1]:.2g} s diverge on the nominal vehicle"
    return (
        f"--dt {args.dt:g} s is above the stable step of the {args.integrator} integrator with the cascaded PID on "
        f"this vehicle (it settles at {stable * 1e3:.3g} ms, not at {2 * stable * 1e3:.3g} ms); try --dt {stable:g}"
    )
