"""Scaling out with ``jax.sharding``: one data axis, batches sharded, parameters replicated.

The same code runs on 1 and N devices: a training step constrains its sampled batch indices to
be split over the mesh's ``data`` axis (so the gathered images, the forward and the backward pass
are data-parallel and XLA inserts the gradient all-reduce), while parameters, optimizer state and
the device-resident dataset stay replicated. Evaluation sweeps split the episode axis.
Multi-host: call :func:`initialize_distributed` first; every process then sees the global mesh.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

DATA_AXIS = "data"


def make_mesh(num_devices: int | None = None, devices: Sequence | None = None) -> Mesh:
    """A 1-D mesh with axis ``data`` over the first ``num_devices`` devices (default: all)."""
    devices = list(devices if devices is not None else jax.devices())
    if num_devices is not None:
        if not 1 <= num_devices <= len(devices):
            raise ValueError(f"asked for {num_devices} devices, {len(devices)} are available")
        devices = devices[:num_devices]
    return Mesh(np.asarray(devices), (DATA_AXIS,))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def batch_sharded(mesh: Mesh) -> NamedSharding:
    """Leading axis split over ``data``, the rest replicated."""
    return NamedSharding(mesh, P(DATA_AXIS))


def constrain_batch(x: jax.Array, mesh: Mesh | None) -> jax.Array:
    """Splits the leading axis of ``x`` over the mesh inside a jitted function (no-op without)."""
    if mesh is None:
        return x
    return jax.lax.with_sharding_constraint(x, batch_sharded(mesh))


def check_divisible(size: int, mesh: Mesh | None, what: str) -> None:
    if mesh is not None and size % mesh.size:
        raise ValueError(
            f"{what} = {size} must be a multiple of the {mesh.size} devices of the mesh"
        )


def put_replicated(tree, mesh: Mesh | None):
    return tree if mesh is None else jax.device_put(tree, replicated(mesh))


def initialize_distributed(
    coordinator_address: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
) -> None:
    """``jax.distributed.initialize`` for multi-host runs (arguments auto-detected on clusters).

    Each process then loads only its own worlds' data (see ``process_slice``) and orbax saves
    and restores the sharded state from every process.
    """
    jax.distributed.initialize(
        coordinator_address=coordinator_address,
        num_processes=num_processes,
        process_id=process_id,
    )


def process_slice(items: Sequence) -> list:
    """The share of ``items`` this process loads (round-robin over processes)."""
    return list(items)[jax.process_index() :: jax.process_count()]
