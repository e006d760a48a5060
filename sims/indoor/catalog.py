"""Scenes by name: procedural (``apartment_<seed>``, ``office_<seed>``), map_server YAML files and
text grids, all through one function."""

from __future__ import annotations

import re
from pathlib import Path

from sims.indoor.floorplan import FloorPlanError, load_map_server, load_text_grid
from sims.indoor.procgen import ProcgenConfig, generate
from sims.indoor.scene import Scene, SceneConfig, build_scene

_PROCEDURAL = re.compile(r"^(apartment|office)_(\d+)$")

# Real buildings shipped as text grids (sims/indoor/plans/CREDITS.md): name -> cell size, metres.
PLANS_DIR = Path(__file__).parent / "plans"
PACKAGED_PLANS = {"willow_offices": 0.1, "willow_core": 0.1}


def load_scene(
    spec: str,
    *,
    resolution: float = 0.1,
    seed: int = 0,
    config: SceneConfig | None = None,
    crop: tuple[float, float, float, float] | None = None,
) -> Scene:
    """A scene from a name or a file.

    Args:
      spec: ``apartment_<seed>`` / ``office_<seed>`` (procedural), a real plan shipped with the
        package (``PACKAGED_PLANS``: ``willow_offices``, ``willow_core``), a map_server ``.yaml``
        path, or a text grid ``.txt`` path.
      resolution: cell size for map_server maps (downsampled) and text grids, metres (the
        packaged plans have their own).
      seed: appearance seed for file-based scenes (procedural scenes use their own seed).
      config: how walls are extruded.
      crop: (x_min, y_min, x_max, y_max) metres for map_server maps.
    """
    config = config or SceneConfig()
    match = _PROCEDURAL.match(spec)
    if match:
        style, num = match.group(1), int(match.group(2))
        plan, obstacles = generate(num, ProcgenConfig(style=style))
        return build_scene(plan, obstacles, seed=num, config=config)
    path = Path(spec)
    if spec in PACKAGED_PLANS:
        plan = load_text_grid(PLANS_DIR / f"{spec}.txt", resolution=PACKAGED_PLANS[spec])
    elif path.suffix in (".yaml", ".yml"):
        plan = load_map_server(path, resolution=resolution, crop=crop)
    elif path.suffix == ".txt":
        plan = load_text_grid(path, resolution=resolution)
    else:
        raise FloorPlanError(
            f"{spec}: not a scene name (apartment_<seed>, office_<seed>, "
            f"{', '.join(PACKAGED_PLANS)}) nor a .yaml or .txt file"
        )
    return build_scene(plan, (), seed=seed, config=config)
