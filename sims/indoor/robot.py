"""The planar differential-drive robot on MJX, shared by the indoor and Duckietown worlds.

The physics model (``mjcf.robot_xml``) holds the robot and a few contact slots, not the scene:
before each action the slots take the shape of the walls and furniture within reach of the
robot, read from a per-scene :class:`ContactTable` (the prisms whose footprint lies within
``radius + max_travel`` of the robot's contact cell, computed once on the host). So there is one
``mjx.Model`` for every scene, only a handful of its geom arrays differ per environment, and
``mjx.step`` runs over batched data, never over a batched model. An action moves the robot at
most ``max_travel`` metres, so no geom outside the slots can be reached during it.

Actions (the thesis's): STOP, FORWARD ``forward_m``, ROTATE_LEFT / ROTATE_RIGHT ``turn_rad``,
each ``substeps`` physics steps (driving steps and one settling step);
:meth:`PlanarRobot.drive` is the continuous (v, omega) form.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from sims import physics
from sims.indoor.mjcf import RobotSpec, robot_xml
from sims.render.columns import Prisms, PrismScene

STOP, FORWARD, ROTATE_LEFT, ROTATE_RIGHT = 0, 1, 2, 3
ACTION_NAMES = ("STOP", "FORWARD", "ROTATE_LEFT", "ROTATE_RIGHT")
_PARK_Z = -1000.0


@struct.dataclass
class RobotParams:
    """Sweepable robot parameters (traced; vmap over them to sweep).

    Attributes:
      forward_m: FORWARD distance, metres (at most the world's ``max_travel``).
      turn_rad: ROTATE_LEFT / ROTATE_RIGHT angle, radians.
      allow_sliding: slide along walls (True) or undo colliding actions (False).
      camera_height: height of the cameras, metres.
      max_speed: |v| limit of the continuous interface, m/s.
      max_turn_rate: |omega| limit of the continuous interface, rad/s.
    """

    forward_m: jax.Array  # ()
    turn_rad: jax.Array  # ()
    allow_sliding: jax.Array  # () bool
    camera_height: jax.Array  # ()
    max_speed: jax.Array  # ()
    max_turn_rate: jax.Array  # ()


def default_robot_params() -> RobotParams:
    """The thesis's robot: FORWARD 0.25 m, ROTATE 15 degrees, sliding, cameras at 1.25 m."""
    return RobotParams(
        forward_m=jnp.float32(0.25),
        turn_rad=jnp.float32(math.radians(15.0)),
        allow_sliding=jnp.bool_(True),
        camera_height=jnp.float32(1.25),
        max_speed=jnp.float32(1.0),
        max_turn_rate=jnp.float32(2.0),
    )


@struct.dataclass
class ContactTable:
    """Which prisms each contact cell of a scene can touch (stack on a leading scene axis).

    Prism ids count the walls first, then the objects (``id - num_walls``); -1 is an empty slot.

    Attributes:
      box: (Hc, Wc, Kb) int32 box prisms within reach of each cell.
      cylinder: (Hc, Wc, Kc) int32 cylinder prisms within reach.
      origin: (2,) world (x, y) of cell (0, 0)'s corner, metres.
      cell: () contact cell size, metres.
    """

    box: jax.Array
    cylinder: jax.Array
    origin: jax.Array
    cell: jax.Array


def reachable_prisms(
    ps: PrismScene,
    origin: np.ndarray,
    shape: tuple[int, int],
    cell: float,
    reach: float,
    height: float,
) -> tuple[list[list[int]], list[list[int]]]:
    """Host: per contact cell (row-major), the box and cylinder prism ids whose footprint's
    bounding box lies within ``reach`` of the cell and whose height overlaps [0, height]."""
    walls, objects = ps.walls, ps.objects
    num_walls = walls.count

    def arrays(p: Prisms, offset: int):
        centre, half, axis = (np.asarray(a, np.float64) for a in (p.centre, p.half, p.axis))
        z, index, is_round = np.asarray(p.z), np.asarray(p.index), np.asarray(p.round)
        c, s = np.abs(axis[:, 0]), np.abs(axis[:, 1])
        ext = np.where(
            is_round[:, None],
            half,
            np.stack([c * half[:, 0] + s * half[:, 1], s * half[:, 0] + c * half[:, 1]], -1),
        )
        keep = (index >= 0) & (z[:, 0] < height) & (z[:, 1] > 0.0)
        ids = np.arange(len(index)) + offset
        return centre[keep], ext[keep], is_round[keep], ids[keep]

    parts = [arrays(walls, 0), arrays(objects, num_walls)]
    centre = np.concatenate([p[0] for p in parts])
    ext = np.concatenate([p[1] for p in parts])
    is_round = np.concatenate([p[2] for p in parts])
    ids = np.concatenate([p[3] for p in parts])
    hc, wc = shape
    boxes, cylinders = [], []
    for r in range(hc):
        cy = origin[1] + (r + 0.5) * cell
        cx = origin[0] + (np.arange(wc) + 0.5) * cell  # (Wc,)
        gap_x = np.maximum(np.abs(cx[:, None] - centre[None, :, 0]) - ext[None, :, 0] - cell / 2, 0)
        gap_y = np.maximum(np.abs(cy - centre[None, :, 1]) - ext[None, :, 1] - cell / 2, 0)
        near = np.hypot(gap_x, gap_y) <= reach  # (Wc, n)
        for c in range(wc):
            sel = near[c]
            boxes.append(ids[sel & ~is_round].tolist())
            cylinders.append(ids[sel & is_round].tolist())
    return boxes, cylinders


def pack_slots(lists: list[list[int]], shape: tuple[int, int], slots: int) -> np.ndarray:
    """(Hc, Wc, slots) int32 of per-cell id lists (row-major), padded with -1."""
    out = np.full((len(lists), max(slots, 0)), -1, np.int32)
    for k, ids in enumerate(lists):
        out[k, : len(ids)] = ids
    return out.reshape(shape + (max(slots, 0),))


@struct.dataclass
class RobotState:
    """One robot's state: a few hundred numbers, no scene.

    Attributes:
      data: MJX data of the robot; ``qpos`` is the pose (x, y, yaw) in metres and radians.
      scene: () int32 index of the scene in the stack.
      goal: the episode's goal (``episodes.Goal``).
      t: () int32 steps taken.
      collisions: () int32 actions with a contact so far.
      collided: () bool whether the last action touched a wall.
      ranges: (R,) float32 range sensor, metres.
      free: (A,) bool A_free (STOP and the rotations always; FORWARD when the box ahead is free).
      path_length: () float32 metres travelled.
    """

    data: mjx.Data
    scene: jax.Array
    goal: object
    t: jax.Array
    collisions: jax.Array
    collided: jax.Array
    ranges: jax.Array
    free: jax.Array
    path_length: jax.Array


@dataclasses.dataclass(frozen=True)
class PlanarRobot:
    """The robot's physics for one stack of scenes (static, hashable).

    Args:
      spec: the robot's build.
      substeps: physics steps per action (>= 2: the last one settles at zero velocity).
      box_slots, cylinder_slots: contact slots of the physics model (the stack's most boxes
        and cylinders within reach of one contact cell).
      max_travel: the farthest one action may move the robot, metres (sets the reach of the
        contact table; FORWARD and velocity commands are clipped to it).
    """

    spec: RobotSpec
    substeps: int
    box_slots: int
    cylinder_slots: int
    max_travel: float
    model: mjx.Model = dataclasses.field(init=False, compare=False, repr=False)

    def __post_init__(self):
        if self.substeps < 2:
            raise ValueError(
                f"substeps must be >= 2 (driving steps + 1 settling), got {self.substeps}"
            )
        step = self.max_travel / (self.substeps - 1)
        if step >= self.spec.radius:
            raise ValueError(
                f"one physics step may move the robot {step:.3g} m (max_travel "
                f"{self.max_travel} over {self.substeps - 1} driving steps), not less than its "
                f"radius {self.spec.radius}: it could pass through thin walls; raise substeps "
                "or lower max_travel"
            )
        _, model = physics.load_model(robot_xml(self.spec, self.box_slots, self.cylinder_slots))
        object.__setattr__(self, "model", model)

    @property
    def dt(self) -> float:
        """Duration of one action, seconds."""
        return self.spec.timestep * self.substeps

    @property
    def reach(self) -> float:
        """How far from the robot's start a geom can be touched during one action, metres."""
        return self.spec.radius + self.max_travel

    def init_data(self, pose: jax.Array) -> mjx.Data:
        """MJX data with the robot at ``pose`` (3,) at rest."""
        return physics.init_data(self.model, pose)

    def slot_model(
        self, walls: Prisms, objects: Prisms, contacts: ContactTable, scene, xy
    ) -> mjx.Model:
        """The physics model with its slots on the prisms within reach of ``xy`` (2,).

        Args:
          walls, objects: the stacked prisms (S, N, ...); contacts: the stacked tables.
          scene: () int32 scene index; xy: (2,) the robot's position, metres.
        """
        hc, wc = contacts.box.shape[1:3]
        cell = jnp.floor((xy - contacts.origin[scene]) / contacts.cell[scene]).astype(jnp.int32)
        row, col = jnp.clip(cell[1], 0, hc - 1), jnp.clip(cell[0], 0, wc - 1)
        num_walls = walls.index.shape[1]

        def gather(ids):
            is_wall = ids < num_walls
            w = jnp.clip(ids, 0, num_walls - 1)
            o = jnp.clip(ids - num_walls, 0, objects.index.shape[1] - 1)

            def pick(a, b):
                mask = is_wall.reshape(is_wall.shape + (1,) * (a.ndim - 2))
                return jnp.where(mask, a[scene, w], b[scene, o])

            centre, half = pick(walls.centre, objects.centre), pick(walls.half, objects.half)
            axis, z = pick(walls.axis, objects.axis), pick(walls.z, objects.z)
            used = ids >= 0
            park = _PARK_Z - 3.0 * jnp.arange(ids.shape[0], dtype=jnp.float32)
            pos = jnp.stack(
                [centre[:, 0], centre[:, 1], jnp.where(used, (z[:, 0] + z[:, 1]) / 2, park)], -1
            )
            hz = jnp.where(used, (z[:, 1] - z[:, 0]) / 2, 0.01)
            half = jnp.where(used[:, None], half, 0.01)
            yaw = jnp.arctan2(axis[:, 1], axis[:, 0])
            zero = jnp.zeros_like(yaw)
            quat = jnp.stack([jnp.cos(yaw / 2), zero, zero, jnp.sin(yaw / 2)], -1)
            return pos, half, hz, quat

        model = self.model
        if self.box_slots:
            pos, half, hz, quat = gather(contacts.box[scene, row, col])
            size = jnp.concatenate([half, hz[:, None]], -1)
            model = physics.with_geoms(model, np.arange(self.box_slots), pos, size, quat)
        if self.cylinder_slots:
            pos, half, hz, quat = gather(contacts.cylinder[scene, row, col])
            size = jnp.stack([half[:, 0], hz, jnp.zeros_like(hz)], -1)
            ids = self.box_slots + np.arange(self.cylinder_slots)
            model = physics.with_geoms(model, ids, pos, size, quat)
        return model

    def drive(
        self,
        model: mjx.Model,
        data: mjx.Data,
        v: jax.Array,
        omega: jax.Array,
        allow_sliding: jax.Array,
    ) -> tuple[mjx.Data, jax.Array, jax.Array]:
        """One action at body velocities (v m/s, omega rad/s), ``dt`` seconds long.

        The first ``substeps - 1`` physics steps drive (at ``substeps / (substeps - 1)`` times
        the velocities, so the action covers v dt and omega dt exactly in free space); the last
        one settles at zero velocity. MuJoCo detects contacts where a step starts, so the
        settling step sees where the drive ended: a contact at the end of the motion counts
        and is pushed back within the action.

        Returns:
          (data, touched: () bool a contact pushed the robot, moved: () metres travelled).
          Without ``allow_sliding`` a touching action is undone (the pose restored, at rest).
        """
        v = jnp.clip(v, -self.max_travel / self.dt, self.max_travel / self.dt)
        drive_steps = self.substeps - 1
        boost = self.substeps / drive_steps
        start = data.qpos

        def ctrl(d, i):
            yaw = d.qpos[2]
            on = (i < drive_steps).astype(jnp.float32) * boost
            return on * jnp.stack([v * jnp.cos(yaw), v * jnp.sin(yaw), omega])

        data, touched = physics.step(model, data, ctrl, self.substeps)
        undo = touched & ~allow_sliding
        qpos = jnp.where(undo, start, data.qpos)
        # an undone pose leaves the kinematics stale; mjx.step recomputes them first and
        # nothing else reads them
        data = data.replace(qpos=qpos, qvel=jnp.where(undo, 0.0, data.qvel))
        return data, touched, jnp.linalg.norm(qpos[:2] - start[:2])

    def command(self, action: jax.Array, params: RobotParams) -> tuple[jax.Array, jax.Array]:
        """(v, omega) of a discrete action over one action's duration."""
        forward = jnp.minimum(params.forward_m, self.max_travel)
        v = jnp.where(action == FORWARD, forward / self.dt, 0.0)
        turn = jnp.where(action == ROTATE_LEFT, 1.0, jnp.where(action == ROTATE_RIGHT, -1.0, 0.0))
        return v, turn * params.turn_rad / self.dt
