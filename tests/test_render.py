"""The ray-casting renderer against MuJoCo's own ray casts (mjx.ray, and mj_ray for cylinders)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from sims.render import (
    PATTERN_CHECKER,
    RenderConfig,
    RenderScene,
    camera_rays,
    cast_rays,
    default_lighting,
    empty_maps,
    geoms_from_model,
    look_at,
    pixel_directions,
    render,
)

# Share of pixels whose geom id must agree with mjx.ray (edge pixels may differ by rounding).
PIXEL_AGREEMENT = 0.99
DEPTH_RTOL = 1e-4
CONFIG = RenderConfig(height=16, width=16, max_dist=1e6, depth=True, segmentation=True)


def random_scene_xml(seed: int, with_cylinders: bool = False) -> str:
    rng = np.random.default_rng(seed)
    geoms = [
        '<geom type="plane" size="0 0 1" rgba=".5 .5 .5 1"/>',
        '<geom type="plane" pos="0 0 3" euler="3.14159 0 0" size="0 0 1" rgba=".9 .9 .9 1"/>',
    ]
    kinds = ["box", "sphere", "capsule"] + (["cylinder"] if with_cylinders else [])
    for _ in range(10):
        kind = kinds[rng.integers(len(kinds))]
        pos = rng.uniform([-4, -4, 0.2], [4, 4, 2.0])
        euler = rng.uniform(-np.pi, np.pi, 3)
        size = rng.uniform(0.15, 0.8, 3)
        geoms.append(
            f'<geom type="{kind}" pos="{pos[0]} {pos[1]} {pos[2]}" euler="{euler[0]} {euler[1]} '
            f'{euler[2]}" size="{size[0]} {size[1]} {size[2]}" rgba="{rng.uniform()} .5 .5 1"/>'
        )
    geoms.append('<geom type="box" pos="0 0 -50" size=".1 .1 .1" rgba="0 0 0 0"/>')  # invisible
    return (
        '<mujoco><asset><material name="m"/></asset><worldbody>'
        + "".join(geoms)
        + "</worldbody></mujoco>"
    )


def random_cameras(seed: int, count: int):
    rng = np.random.default_rng(seed)
    eyes, mats = [], []
    for _ in range(count):
        eye = rng.uniform([-3, -3, 0.3], [3, 3, 2.5])
        yaw = rng.uniform(-np.pi, np.pi)
        target = eye + np.array([np.cos(yaw), np.sin(yaw), rng.uniform(-0.6, 0.6)])
        eyes.append(eye.astype(np.float32))
        mats.append(look_at(eye, target))
    return np.stack(eyes), np.stack(mats)


def _scene(xml):
    mm = mujoco.MjModel.from_xml_string(xml)
    md = mujoco.MjData(mm)
    mujoco.mj_forward(mm, md)
    m, d = mjx.put_model(mm), mjx.put_data(mm, md)
    geoms = geoms_from_model(m, d, np.arange(mm.ngeom))
    return mm, md, m, d, RenderScene(geoms, empty_maps(), default_lighting())


@pytest.mark.parametrize("seed", [0, 1])
def test_renderer_matches_mjx_ray(seed):
    _, _, m, d, scene = _scene(random_scene_xml(seed))
    eyes, mats = random_cameras(seed + 100, 4)
    frames = jax.jit(jax.vmap(render, in_axes=(None, 0, 0, None)), static_argnums=3)(
        scene, eyes, mats, CONFIG
    )

    def oracle(eye, mat):
        dirs = camera_rays(eye, mat, CONFIG)
        return jax.vmap(lambda v: mjx.ray(m, d, eye, v))(dirs)

    dist, gid = jax.jit(jax.vmap(oracle))(jnp.asarray(eyes), jnp.asarray(mats))
    idx = np.asarray(frames.geom).reshape(4, -1)
    ours = np.where(idx >= 0, np.asarray(scene.geoms.model_id)[np.maximum(idx, 0)], -1)
    gid = np.asarray(gid)
    agree = ours == gid
    assert agree.mean() >= PIXEL_AGREEMENT, f"only {agree.mean():.4f} of pixels agree"
    hit = agree & (gid >= 0)
    np.testing.assert_allclose(
        np.asarray(frames.depth).reshape(4, -1)[hit],
        np.asarray(dist)[hit],
        rtol=DEPTH_RTOL,
        atol=1e-4,
    )
    assert len(np.unique(gid[gid >= 0])) >= 3, "the random views should see several geoms"
    assert frames.rgb.dtype == jnp.uint8 and frames.rgb.shape == (4, 16, 16, 3)


def test_cylinders_match_mj_ray():
    mm, md, _, _, scene = _scene(random_scene_xml(3, with_cylinders=True))
    assert (mm.geom_type == mujoco.mjtGeom.mjGEOM_CYLINDER).any()
    eyes, mats = random_cameras(7, 3)
    frames = jax.jit(jax.vmap(render, in_axes=(None, 0, 0, None)), static_argnums=3)(
        scene, eyes, mats, CONFIG
    )
    agree, total = 0, 0
    for c, (eye, mat) in enumerate(zip(eyes, mats, strict=True)):
        dirs = np.asarray(pixel_directions(CONFIG), np.float64) @ mat.T.astype(np.float64)
        idx = np.asarray(frames.geom[c]).ravel()
        ours = np.where(idx >= 0, np.asarray(scene.geoms.model_id)[np.maximum(idx, 0)], -1)
        geomid = np.zeros(1, np.int32)
        for k, v in enumerate(dirs):
            mujoco.mj_ray(mm, md, eye.astype(np.float64), v, None, 1, -1, geomid)
            agree += int(geomid[0] == ours[k])
            total += 1
    assert agree / total >= PIXEL_AGREEMENT


def test_shading_depth_and_labels():
    xml = (
        '<mujoco><worldbody><geom type="plane" size="0 0 1" rgba="1 1 1 1"/>'
        '<geom type="box" pos="3 0 1" size=".1 2 1" rgba="1 0 0 1"/></worldbody></mujoco>'
    )
    _, _, _, _, scene = _scene(xml)
    cfg = RenderConfig(height=8, width=12, hfov_deg=90.0, depth=True, segmentation=True)
    mat = look_at([0, 0, 1], [1, 0, 1])
    draw = jax.jit(render, static_argnums=3)
    frame = draw(scene, np.array([0, 0, 1.0], np.float32), mat, cfg)
    assert frame.rgb.shape == (8, 12, 3) and frame.depth.shape == (8, 12)
    centre = frame.depth[4, 6]
    assert abs(float(centre) - 2.9) < 0.05  # the box's front face is at x = 2.9
    # the wall is red, the floor below it is grey-white; a plain colour stays plain
    assert frame.rgb[3, 6, 0] > 2 * frame.rgb[3, 6, 1]
    assert int(frame.label[7, 6]) == 0 and int(frame.label[3, 6]) == 1
    # a checker pattern breaks up the plain floor
    geoms = scene.geoms.replace(
        pattern=jnp.array([PATTERN_CHECKER, 0]), pattern_scale=jnp.array([0.25, 1.0])
    )
    frame2 = draw(scene.replace(geoms=geoms), np.array([0, 0, 1.0], np.float32), mat, cfg)
    assert len(np.unique(np.asarray(frame2.rgb)[7].reshape(-1, 3), axis=0)) > 1


def test_cast_rays_bad_shapes():
    _, _, _, _, scene = _scene(random_scene_xml(0))
    with pytest.raises(ValueError, match="dirs"):
        cast_rays(scene.geoms, jnp.zeros(3), jnp.zeros((4, 2)))
    with pytest.raises(ValueError, match="image size"):
        RenderConfig(height=0)


def test_column_caster_matches_the_general_caster():
    """The fast path of the indoor cameras and range sensor against ``cast_rays``: the same
    geom index and depth per pixel on a procedural apartment (walls, furniture boxes, a round
    table), cameras above and below the furniture tops."""
    from sims.indoor import StackConfig, load_scene, stack_scenes
    from sims.indoor.stack import prisms_of, scene_view
    from sims.render.columns import cast_columns, cast_horizontal, horizontal_camera, render_columns

    arrays, _ = stack_scenes([load_scene("apartment_0")], StackConfig(goal_pool=1))
    view = scene_view(arrays, 0, default_lighting())
    prisms = prisms_of(arrays, 0)
    free = np.argwhere(np.asarray(arrays.free[0]))
    rng = np.random.default_rng(0)
    cells = free[rng.choice(len(free), 6, replace=False)]
    xy = np.asarray(arrays.origin[0]) + (cells[:, ::-1] + 0.5) * float(arrays.cell[0])
    heights = np.array([1.25, 1.25, 1.25, 0.3, 0.6, 2.2], np.float32)
    eyes = np.concatenate([xy, heights[:, None]], 1).astype(np.float32)
    yaws = rng.uniform(-np.pi, np.pi, 6).astype(np.float32)
    config = RenderConfig(height=17, width=16, max_dist=30.0, depth=True, segmentation=True)

    def both(eye, yaw):
        fast = cast_columns(prisms, eye, yaw, config)
        dirs = camera_rays(eye, horizontal_camera(eye, yaw), config)
        slow = cast_rays(view.geoms, eye, dirs, config.max_dist)
        ang = yaw + jnp.linspace(-np.pi, np.pi, 24, endpoint=False)
        flat = jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)
        ranges = cast_horizontal(prisms, eye, flat)
        ranges_slow = cast_rays(view.geoms, eye, jnp.concatenate([flat, 0 * flat[:, :1]], -1))
        rgb = render_columns(view, prisms, eye, yaw, config).rgb
        rgb_slow = render(view, eye, horizontal_camera(eye, yaw), config).rgb
        return fast, slow, ranges, ranges_slow, rgb, rgb_slow

    eyes, yaws = jnp.asarray(eyes), jnp.asarray(yaws)
    fast, slow, ranges, ranges_slow, rgb, rgb_slow = jax.jit(jax.vmap(both))(eyes, yaws)
    agree = np.asarray(fast.index) == np.asarray(slow.index)
    assert agree.mean() >= PIXEL_AGREEMENT, f"only {agree.mean():.4f} of pixels agree"
    hit = agree & (np.asarray(slow.index) >= 0)
    np.testing.assert_allclose(
        np.asarray(fast.dist)[hit], np.asarray(slow.dist)[hit], rtol=DEPTH_RTOL, atol=1e-4
    )
    seen = {int(k) for k in np.unique(np.asarray(slow.index)) if k >= 0}
    furniture = {int(k) for k in np.asarray(prisms.objects.index) if k >= 0}
    assert len(seen) >= 6 and seen & furniture, "the views should see walls and furniture"
    # the same shading from analytic normals: colours agree to a rounding step
    diff = np.abs(np.asarray(rgb, int) - np.asarray(rgb_slow, int)).max(-1)
    assert (diff <= 1).mean() >= PIXEL_AGREEMENT, f"{(diff <= 1).mean():.4f} of colours agree"
    np.testing.assert_array_equal(np.asarray(ranges.index), np.asarray(ranges_slow.index))
    np.testing.assert_allclose(ranges.dist, ranges_slow.dist, rtol=DEPTH_RTOL)
