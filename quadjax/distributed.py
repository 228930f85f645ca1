"""Fleets over several processes (one per host): JAX's multi-controller runtime, as quadjax uses it.

Every process runs the same program. :func:`initialize` joins them (``jax.distributed.initialize``: a
coordinator address, the number of processes and this one's id, or nothing under SLURM, Open MPI or
another launcher JAX detects); :func:`quadjax.vehicle_mesh` then spans every process's devices, and
:func:`quadjax.shard_vehicles` places each process's share of the fleet on its own devices (every process
builds the same whole fleet, from the same seed, and keeps its share). ``jit(vmap(rollout))`` runs each
share where it lies: vehicles do not interact, so nothing crosses between hosts but the results one asks
for: :func:`local_part` (this process's vehicles and their indices in the fleet) or :func:`gather` (the whole
fleet on every process, for the small arrays a summary needs).

    quadjax.distributed.initialize("node0:12355", num_processes=2, process_id=RANK)
    mesh = quadjax.vehicle_mesh()
    params, states = quadjax.shard_vehicles(params, mesh), quadjax.shard_vehicles(states, mesh)
    final = jax.jit(jax.vmap(rollout_one))(params, states)
    index, mine = quadjax.distributed.local_part(final)

On the CPU the processes exchange arrays through Gloo (``jax_cpu_collectives_implementation``), which
:func:`initialize` selects.
"""

from __future__ import annotations

from typing import Any, Optional

import jax
import numpy as np

__all__ = ["gather", "initialize", "local_part"]


def initialize(
    coordinator_address: Optional[str] = None,
    num_processes: Optional[int] = None,
    process_id: Optional[int] = None,
) -> tuple[int, int]:
    """Join the processes of one run; returns ``(process_id, process_count)``. Call it before any computation.

    With no arguments JAX reads them from the launcher (SLURM's ``srun``, Open MPI, ...); otherwise give all
    three: ``coordinator_address`` as ``host:port`` of process 0 (every process passes the same), the number
    of processes and this one's id (0 .. num_processes - 1).

    Raises:
      ValueError: some but not all three given, or an id outside ``0 .. num_processes - 1``.
    """
    given = [a is not None for a in (coordinator_address, num_processes, process_id)]
    if any(given) and not all(given):
        raise ValueError(
            "quadjax.distributed.initialize: give coordinator_address, num_processes and process_id together "
            "(or none, to read them from the launcher)"
        )
    if all(given) and not (isinstance(num_processes, int) and num_processes >= 1 and 0 <= process_id < num_processes):
        raise ValueError(
            f"quadjax.distributed.initialize: process_id = {process_id!r} with num_processes = {num_processes!r}: "
            f"expected 0 <= process_id < num_processes"
        )
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if all(given):
        jax.distributed.initialize(coordinator_address, num_processes=num_processes, process_id=process_id)
    else:
        jax.distributed.initialize()
    return jax.process_index(), jax.process_count()


def local_part(tree: Any) -> tuple[np.ndarray, Any]:
    """This process's vehicles of a fleet sharded along its leading axis: ``(indices in the fleet, tree of
    numpy arrays)``, in fleet order. Leaves without a leading axis come back whole."""
    leaves = jax.tree.leaves(tree)
    ref = next((x for x in leaves if np.ndim(x) > 0), None)
    if ref is None:
        return np.zeros(0, int), jax.tree.map(np.asarray, tree)
    rows = _rows(ref)
    order = np.argsort([r.start for r in rows])

    def one(x):
        if np.ndim(x) == 0:
            return np.asarray(x)
        shards = sorted(_unique_shards(x), key=lambda s: s.index[0].start or 0)
        return np.concatenate([np.asarray(s.data) for s in shards])

    index = np.concatenate([np.arange(rows[k].start, rows[k].stop) for k in order])
    return index, jax.tree.map(one, tree)


def gather(tree: Any) -> Any:
    """Every leaf of a fleet whole, on every process (numpy). For the small arrays of a summary: a fleet's
    recorded trajectories are better read where they lie (:func:`local_part`)."""
    from jax.experimental import multihost_utils

    return jax.tree.map(lambda x: np.asarray(multihost_utils.process_allgather(x, tiled=True)), tree)


def _unique_shards(x: jax.Array) -> list:
    """The addressable shards of ``x``, one per distinct block of rows (replicas dropped)."""
    seen, out = set(), []
    for s in x.addressable_shards:
        key = (s.index[0].start, s.index[0].stop)
        if key not in seen:
            seen.add(key)
            out.append(s)
    return out


def _rows(x: jax.Array) -> list[slice]:
    n = x.shape[0]
    return [slice(s.index[0].start or 0, n if s.index[0].stop is None else s.index[0].stop) for s in _unique_shards(x)]
