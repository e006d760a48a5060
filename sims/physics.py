"""The physics layer: every call into MuJoCo MJX that the worlds make, in one thin module.

As in mujoco_playground's ``_src/mjx_env.py``, the task logic (actions, episodes, sensors) never
calls ``mjx`` itself: it builds a model once (:func:`load_model`), makes data at a pose
(:func:`init_data`), advances it with :func:`step` and asks :func:`in_contact` whether the
constraint solver pushed the robot. Models are never batched: a world keeps one ``mjx.Model``
and batches only the data (a per-environment copy of a model's few scene-dependent arrays, set
with :func:`with_geoms`, is the exception the worlds use for their contact slots).

Contacts go through MJX's public API only: the constraint force ``qfrc_constraint`` (the models
here have no joint limits, tendons or equality constraints, so every constraint is a contact).
MJX keeps its contact list in the private ``Data._impl``; ``tests/test_physics.py`` checks that
the public answer agrees with it and fails loudly if that private field moves.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

# Constraint forces below this (newtons, newton-metres) are solver round-off, not a contact.
CONTACT_FORCE_TOL = 1e-6


def load_model(xml: str) -> tuple[mujoco.MjModel, mjx.Model]:
    """(MuJoCo model, MJX model) of an MJCF text. Call it outside ``jit`` (it builds arrays)."""
    mj_model = mujoco.MjModel.from_xml_string(xml)
    return mj_model, mjx.put_model(mj_model)


def init_data(model: mjx.Model, qpos: jax.Array, qvel: jax.Array | None = None) -> mjx.Data:
    """MJX data at ``qpos`` (nq,) with velocity ``qvel`` (nv,) (default 0).

    Only the kinematics are computed (body and geom poses): ``mjx.step`` recomputes everything
    else from ``qpos``, ``qvel`` and ``ctrl`` first, and skipping ``mjx.forward`` here keeps
    the collision and solver code out of ``reset``.
    """
    data = mjx.make_data(model)
    qvel = jnp.zeros(model.nv, jnp.float32) if qvel is None else qvel
    data = data.replace(qpos=jnp.asarray(qpos, jnp.float32), qvel=jnp.asarray(qvel, jnp.float32))
    return mjx.kinematics(model, data)


def in_contact(data: mjx.Data) -> jax.Array:
    """() bool: a contact pushed the bodies in the last step (non-zero constraint force)."""
    return jnp.any(jnp.abs(data.qfrc_constraint) > CONTACT_FORCE_TOL)


def step(
    model: mjx.Model,
    data: mjx.Data,
    ctrl: jax.Array | Callable[[mjx.Data, jax.Array], jax.Array],
    n_substeps: int,
) -> tuple[mjx.Data, jax.Array]:
    """Advances ``data`` by ``n_substeps`` physics steps in one ``lax.scan``.

    Args:
      model: the model (one for all environments).
      data: the data of one environment.
      ctrl: (nu,) controls, or a function ``ctrl(data, i)`` of the data and the substep index
        (() int32) evaluated every substep (world-frame velocity targets that follow the
        robot's heading, a last substep that settles).
      n_substeps: physics steps (static).

    Returns:
      (data after the substeps, () bool whether any substep was in contact).
    """
    ctrl_fn = ctrl if callable(ctrl) else (lambda _d, _i: ctrl)

    def substep(d, i):
        d = mjx.step(model, d.replace(ctrl=ctrl_fn(d, i)))
        return d, in_contact(d)

    data, touched = jax.lax.scan(substep, data, jnp.arange(n_substeps))
    return data, jnp.any(touched)


def with_geoms(
    model: mjx.Model, ids, pos: jax.Array, size: jax.Array, quat: jax.Array
) -> mjx.Model:
    """The model with geoms ``ids`` (static, (n,)) moved to ``pos`` (n, 3), resized to ``size``
    (n, 3) and turned to ``quat`` (n, 4); their bounding radii follow the size.

    For geoms of the world body: ``mjx.step`` reads their pose and size from the model, so a
    vmapped caller gives each environment its own few geoms without batching the rest.
    """
    rbound = jnp.linalg.norm(size, axis=-1)
    return model.replace(
        geom_pos=model.geom_pos.at[ids].set(pos),
        geom_size=model.geom_size.at[ids].set(size),
        geom_quat=model.geom_quat.at[ids].set(quat),
        geom_rbound=model.geom_rbound.at[ids].set(rbound),
    )


def data_bytes(data: mjx.Data) -> int:
    """Bytes of one environment's data (sum over its arrays)."""
    return int(sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(data)))
