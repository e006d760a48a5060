"""The MJCF of a scene with the robot: walls and furniture as static geoms, a planar robot.

The robot is a body on slide-x, slide-y and hinge-yaw joints driven by velocity actuators whose
gains are set to mass / timestep (inertia / timestep for yaw): with MuJoCo's semi-implicit
Euler step such an actuator reaches its target velocity in one substep, so a FORWARD of 0.25 m
in open space moves exactly 0.25 m. Its collision geom is a sphere of the robot's radius whose
centre is at that height; walls and furniture collide with it frictionlessly (condim 1), which
is what lets it slide along walls.

Scene geoms occupy fixed slots (``Layout``): floor, ceiling, ``max_boxes`` boxes,
``max_cylinders`` cylinders; unused slots are tiny, invisible and far below the floor. Scenes
with the same layout compile to models of identical structure, so their geometry can be
stacked and vmapped.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from sims.indoor.scene import MAP_FLOOR, MAP_WALL, Scene, write_atomic

FLOOR_GEOM, CEILING_GEOM, FIRST_BOX_GEOM = 0, 1, 2
LABEL_FLOOR, LABEL_CEILING, LABEL_WALL, LABEL_FURNITURE = 0, 1, 2, 3
_PAD_Z = -1000.0


@dataclasses.dataclass(frozen=True)
class RobotSpec:
    """The robot's static build (metres, kilograms, seconds).

    Attributes:
      radius: collision radius (and visual body radius).
      body_height: visual body height.
      mass: body mass.
      yaw_inertia: moment of inertia about the vertical axis, kg m^2.
      timestep: physics step.
      camera_height: height of the front and back cameras (visual markers only; the
        rendered camera height is a traced parameter).
      max_geom_pairs: MJX broadphase of the full-scene MJCF (``scene_xml``, for viewers): only
        this many nearest scene geoms are collided. The worlds' physics model
        (``robot_xml``) collides contact slots instead.
      solver_iterations: constraint solver iterations per physics step (MuJoCo's
        ``iterations``); the robot's frictionless contacts converge in one or two.
      line_search_iterations: the solver's line-search iterations (``ls_iterations``).
    """

    radius: float = 0.2
    body_height: float = 0.5
    mass: float = 10.0
    yaw_inertia: float = 0.2
    timestep: float = 0.05
    camera_height: float = 1.25
    max_geom_pairs: int = 8
    solver_iterations: int = 4
    line_search_iterations: int = 8


@dataclasses.dataclass(frozen=True)
class Layout:
    """Geom slots shared by scenes that are vmapped together."""

    max_boxes: int
    max_cylinders: int

    @property
    def num_scene_geoms(self) -> int:
        return 2 + self.max_boxes + self.max_cylinders

    @staticmethod
    def fit(scenes) -> Layout:
        """The smallest layout that holds every scene (at least one cylinder slot)."""
        return Layout(
            max_boxes=max(len(s.boxes) for s in scenes),
            max_cylinders=max(1, max(len(s.cylinders) for s in scenes)),
        )


def _f(*v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def _map_colour(scene: Scene, which: int, x: float, y: float) -> np.ndarray:
    plan = scene.plan
    r, c = plan.cell_of(np.array([x, y]))
    r = int(np.clip(r, 0, plan.shape[0] - 1))
    c = int(np.clip(c, 0, plan.shape[1] - 1))
    return scene.maps[which, r, c, :3] / 255.0


def scene_xml(scene: Scene, robot: RobotSpec = RobotSpec(), layout: Layout | None = None) -> str:
    """The MJCF text of ``scene``; the keyframe "start" puts the robot on a free cell.

    The joints measure the robot's absolute pose: qpos = (x, y, yaw) in metres and radians.
    """
    layout = layout or Layout.fit([scene])
    if len(scene.boxes) > layout.max_boxes or len(scene.cylinders) > layout.max_cylinders:
        raise ValueError(
            f"{scene.name}: {len(scene.boxes)} boxes / {len(scene.cylinders)} cylinders exceed "
            f"the layout's {layout.max_boxes} / {layout.max_cylinders}"
        )
    plan, cfg = scene.plan, scene.config
    x0, y0, x1, y1 = plan.extent
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    dt = robot.timestep
    floor_rgb = np.median(scene.maps[MAP_FLOOR, ..., :3].reshape(-1, 3), axis=0) / 255
    wall_geom = f'contype="1" conaffinity="1" condim="1" solref="{_f(2 * dt)} 1"'
    lines = [
        f"<mujoco model={quoteattr(scene.name)}>",
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{_f(dt)}" integrator="Euler" gravity="0 0 0"/>',
        f'  <custom><numeric name="max_geom_pairs" data="{robot.max_geom_pairs}"/></custom>',
        '  <visual><headlight ambient="0.4 0.4 0.4" diffuse="0.5 0.5 0.5"/>'
        '<map znear="0.01"/><global offwidth="640" offheight="480"/></visual>',
        "  <asset>",
        '    <texture name="floor" type="2d" builtin="checker" width="256" height="256" '
        f'rgb1="{_f(*floor_rgb)}" rgb2="{_f(*(floor_rgb * 0.8))}"/>',
        '    <material name="floor" texture="floor" '
        f'texrepeat="{_f((x1 - x0) / (2 * cfg.floor_tile), (y1 - y0) / (2 * cfg.floor_tile))}"/>',
        '    <material name="plain"/>',
        "  </asset>",
        "  <worldbody>",
        f'    <light directional="true" pos="{_f(cx, cy, 10)}" dir="-0.4 -0.25 -1" '
        'diffuse="0.6 0.6 0.6"/>',
        f'    <geom name="floor" type="plane" pos="{_f(cx, cy, 0)}" size="0 0 0.05" '
        f'rgba="{_f(*floor_rgb, 1)}" contype="0" conaffinity="0"/>',
        f'    <geom name="ceiling" type="plane" pos="{_f(cx, cy, cfg.wall_height)}" '
        f'euler="{_f(math.pi, 0, 0)}" size="0 0 0.05" '
        f'rgba="0.92 0.92 0.92 {1 if cfg.ceiling else 0}" '
        'contype="0" conaffinity="0" group="1"/>',
    ]
    for i in range(layout.max_boxes):
        if i < len(scene.boxes):
            bx, by, bz, hx, hy, hz = scene.boxes[i]
            if i < scene.num_wall_boxes:
                rgb = _map_colour(scene, MAP_WALL, bx, by)
            else:
                rgb = scene.furniture_rgb[i - scene.num_wall_boxes]
            yaw = 0.0 if scene.box_yaw is None else float(scene.box_yaw[i])
            euler = f'euler="0 0 {_f(yaw)}" ' if yaw else ""
            lines.append(
                f'    <geom name="box{i}" type="box" pos="{_f(bx, by, bz)}" '
                f'size="{_f(hx, hy, hz)}" {euler}'
                f'rgba="{_f(*rgb, 1)}" {wall_geom}/>'
            )
        else:
            lines.append(
                f'    <geom name="box{i}" type="box" pos="{_f(0, 0, _PAD_Z - 3 * i)}" '
                f'size="0.01 0.01 0.01" rgba="0 0 0 0" {wall_geom}/>'
            )
    n_fb = len(scene.boxes) - scene.num_wall_boxes
    for i in range(layout.max_cylinders):
        if i < len(scene.cylinders):
            px, py, pz, r, hh = scene.cylinders[i]
            rgb = scene.furniture_rgb[n_fb + i]
            lines.append(
                f'    <geom name="cyl{i}" type="cylinder" pos="{_f(px, py, pz)}" '
                f'size="{_f(r, hh)}" '
                f'rgba="{_f(*rgb, 1)}" {wall_geom}/>'
            )
        else:
            lines.append(
                f'    <geom name="cyl{i}" type="cylinder" pos="{_f(0, 0, _PAD_Z - 3 * i - 1)}" '
                f'size="0.01 0.01" rgba="0 0 0 0" {wall_geom}/>'
            )
    free_rc = np.argwhere(plan.free)
    sx, sy = plan.center_of(free_rc[len(free_rc) // 2])
    r, h = robot.radius, robot.body_height
    kv_xy, kv_yaw = robot.mass / dt, robot.yaw_inertia / dt
    lines += [
        '    <body name="robot" pos="0 0 0">',
        '      <joint name="x" type="slide" axis="1 0 0"/>',
        '      <joint name="y" type="slide" axis="0 1 0"/>',
        '      <joint name="yaw" type="hinge" axis="0 0 1"/>',
        f'      <inertial pos="0 0 0" mass="{_f(robot.mass)}" '
        f'diaginertia="{_f(robot.yaw_inertia, robot.yaw_inertia, robot.yaw_inertia)}"/>',
        f'      <geom name="robot_collision" type="sphere" pos="0 0 {_f(r)}" size="{_f(r)}" '
        f'rgba="0.2 0.3 0.8 0" contype="1" conaffinity="1" condim="1" '
        f'solref="{_f(2 * dt)} 1" group="3"/>',
        f'      <geom name="robot_body" type="cylinder" pos="0 0 {_f(h / 2)}" '
        f'size="{_f(r, h / 2)}" '
        'rgba="0.2 0.3 0.8 1" contype="0" conaffinity="0" group="2"/>',
        f'      <geom name="robot_nose" type="box" pos="{_f(r * 0.8, 0, h)}" '
        f'size="{_f(r * 0.25, 0.04, 0.02)}" '
        'rgba="0.9 0.2 0.1 1" contype="0" conaffinity="0" group="2"/>',
        f'      <camera name="front" pos="0 0 {_f(robot.camera_height)}" '
        'xyaxes="0 -1 0 0 0 1" fovy="90"/>',
        f'      <camera name="back" pos="0 0 {_f(robot.camera_height)}" '
        'xyaxes="0 1 0 0 0 1" fovy="90"/>',
        "    </body>",
        "  </worldbody>",
        "  <actuator>",
        f'    <velocity name="vx" joint="x" kv="{_f(kv_xy)}"/>',
        f'    <velocity name="vy" joint="y" kv="{_f(kv_xy)}"/>',
        f'    <velocity name="wz" joint="yaw" kv="{_f(kv_yaw)}"/>',
        "  </actuator>",
        f'  <keyframe><key name="start" qpos="{_f(sx, sy, 0)}"/></keyframe>',
        "</mujoco>",
    ]
    return "\n".join(lines) + "\n"


def robot_xml(robot: RobotSpec, box_slots: int, cylinder_slots: int) -> str:
    """The physics model of the worlds: the planar robot and contact slots, nothing else.

    The robot is the one of :func:`scene_xml` (slide-x, slide-y, hinge-yaw joints, velocity
    actuators, a frictionless collision sphere). The scene is not in this model: ``box_slots``
    boxes and ``cylinder_slots`` capsules of the world body stand in for the few walls and
    pieces of furniture near the robot, moved there before every action
    (``sims.physics.with_geoms``); unused slots wait far below the floor. Only the robot's
    sphere collides with the slots (contype / conaffinity), the slots never with each other;
    everything MJX does not need is disabled (gravity, limits, equality, friction loss,
    warm start).
    """
    dt = robot.timestep
    solref = f'solref="{_f(2 * dt)} 1"'
    slot = f'contype="0" conaffinity="1" condim="1" {solref}'
    lines = [
        '<mujoco model="planar_robot">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{_f(dt)}" integrator="Euler" gravity="0 0 0" solver="Newton" '
        f'iterations="{robot.solver_iterations}" '
        f'ls_iterations="{robot.line_search_iterations}">',
        '    <flag eulerdamp="disable" frictionloss="disable" limit="disable" '
        'equality="disable" warmstart="disable"/>',
        "  </option>",
        "  <worldbody>",
    ]
    for i in range(box_slots):
        lines.append(
            f'    <geom name="box_slot{i}" type="box" pos="0 0 {_f(_PAD_Z - 3 * i)}" '
            f'size="0.01 0.01 0.01" {slot}/>'
        )
    for i in range(cylinder_slots):
        # upright cylinders collide as capsules of their radius and height: the same contact
        # as the cylinder's side at the robot's height, with MJX's primitive capsule test
        # instead of its iterative cylinder one
        lines.append(
            f'    <geom name="cylinder_slot{i}" type="capsule" '
            f'pos="0 0 {_f(_PAD_Z - 3 * i - 1)}" size="0.01 0.01" {slot}/>'
        )
    r = robot.radius
    kv_xy, kv_yaw = robot.mass / dt, robot.yaw_inertia / dt
    lines += [
        '    <body name="robot" pos="0 0 0">',
        '      <joint name="x" type="slide" axis="1 0 0"/>',
        '      <joint name="y" type="slide" axis="0 1 0"/>',
        '      <joint name="yaw" type="hinge" axis="0 0 1"/>',
        f'      <inertial pos="0 0 0" mass="{_f(robot.mass)}" '
        f'diaginertia="{_f(robot.yaw_inertia, robot.yaw_inertia, robot.yaw_inertia)}"/>',
        f'      <geom name="robot_collision" type="sphere" pos="0 0 {_f(r)}" size="{_f(r)}" '
        f'contype="1" conaffinity="0" condim="1" {solref}/>',
        "    </body>",
        "  </worldbody>",
        "  <actuator>",
        f'    <velocity name="vx" joint="x" kv="{_f(kv_xy)}"/>',
        f'    <velocity name="vy" joint="y" kv="{_f(kv_xy)}"/>',
        f'    <velocity name="wz" joint="yaw" kv="{_f(kv_yaw)}"/>',
        "  </actuator>",
        "</mujoco>",
    ]
    return "\n".join(lines) + "\n"


def write_mjcf(
    path: str | os.PathLike, scene: Scene, robot: RobotSpec = RobotSpec(), layout=None
) -> Path:
    """Writes the scene's MJCF atomically (open it with ``python -m mujoco.viewer --mjcf=PATH``)."""
    return write_atomic(path, scene_xml(scene, robot, layout))


def scene_appearance(scene: Scene, layout: Layout) -> dict[str, np.ndarray]:
    """Per-slot (num_scene_geoms, ...) renderer side arrays.

    Keys: rgb2, pattern, pattern_scale, texture, label.
    """
    n = layout.num_scene_geoms
    texture = np.full(n, -1, np.int32)
    label = np.full(n, LABEL_FURNITURE, np.int32)
    scale = np.full(n, scene.config.wall_pattern_scale, np.float32)
    pattern = np.zeros(n, np.int32)
    texture[FLOOR_GEOM], label[FLOOR_GEOM], scale[FLOOR_GEOM] = (
        MAP_FLOOR,
        LABEL_FLOOR,
        scene.config.floor_tile,
    )
    label[CEILING_GEOM] = LABEL_CEILING
    walls = slice(FIRST_BOX_GEOM, FIRST_BOX_GEOM + scene.num_wall_boxes)
    texture[walls], label[walls] = MAP_WALL, LABEL_WALL
    rgb2 = np.full((n, 3), 0.0, np.float32)
    return {
        "rgb2": rgb2,
        "pattern": pattern,
        "pattern_scale": scale,
        "texture": texture,
        "label": label,
    }
