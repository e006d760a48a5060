"""Floor plans as occupancy grids: the ROS map_server format, plain text grids, and their clean-up.

A :class:`FloorPlan` is an (H, W) grid in which row 0 is the southmost row (smallest y) and
column 0 the westmost (smallest x), so cell (r, c) covers x in origin_x + [c, c + 1) * resolution
and y in origin_y + [r, r + 1) * resolution. Image files store the northmost row first; the
loaders flip them.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np

FREE, WALL, UNKNOWN = 0, 1, 2


class FloorPlanError(ValueError):
    """A floor-plan file or array is malformed; the message names the file and the field."""


@dataclasses.dataclass(frozen=True)
class FloorPlan:
    """An occupancy grid of a building.

    Attributes:
      cells: (H, W) uint8, FREE (0), WALL (1) or UNKNOWN (2); row 0 is the southmost row.
      resolution: cell size, metres.
      origin: world (x, y) of the south-west corner of cell (0, 0), metres.
      name: a short name for files and datasets.
      rooms: (H, W) int32 room id per cell (-1 where none is known), for appearance.
      room_kinds: per room id, a kind ("room", "corridor", ...) that picks its style.
      origin_yaw: the map_server origin's yaw, radians; recorded, the grid is not rotated.
    """

    cells: np.ndarray
    resolution: float
    origin: tuple[float, float] = (0.0, 0.0)
    name: str = "floorplan"
    rooms: np.ndarray | None = None
    room_kinds: tuple[str, ...] = ()
    origin_yaw: float = 0.0

    def __post_init__(self):
        cells = np.asarray(self.cells)
        if cells.ndim != 2 or min(cells.shape) < 3:
            raise FloorPlanError(
                f"{self.name}: cells must be a 2-D grid of at least 3x3, got {cells.shape}"
            )
        if not np.isin(cells, (FREE, WALL, UNKNOWN)).all():
            raise FloorPlanError(
                f"{self.name}: cells must hold only 0 (free), 1 (wall), 2 (unknown)"
            )
        if not (self.resolution > 0 and math.isfinite(self.resolution)):
            raise FloorPlanError(f"{self.name}: resolution must be positive, got {self.resolution}")
        if self.rooms is not None and np.shape(self.rooms) != cells.shape:
            raise FloorPlanError(
                f"{self.name}: rooms {np.shape(self.rooms)} != cells {cells.shape}"
            )
        if not (cells == FREE).any():
            raise FloorPlanError(f"{self.name}: the plan has no free cell")

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.cells.shape)

    @property
    def free(self) -> np.ndarray:
        """(H, W) bool: cells the robot may occupy (before inflation)."""
        return self.cells == FREE

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the grid, metres."""
        h, w = self.shape
        x0, y0 = self.origin
        return (x0, y0, x0 + w * self.resolution, y0 + h * self.resolution)

    def free_area(self) -> float:
        """Free floor area, square metres."""
        return float(self.free.sum()) * self.resolution**2

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) int (row, col) of world points (..., 2) (x, y)."""
        xy = np.asarray(xy, np.float64)
        col = np.floor((xy[..., 0] - self.origin[0]) / self.resolution)
        row = np.floor((xy[..., 1] - self.origin[1]) / self.resolution)
        return np.stack([row, col], -1).astype(np.int64)

    def center_of(self, rc: np.ndarray) -> np.ndarray:
        """(..., 2) world (x, y) of the centres of cells (..., 2) (row, col)."""
        rc = np.asarray(rc, np.float64)
        x = self.origin[0] + (rc[..., 1] + 0.5) * self.resolution
        y = self.origin[1] + (rc[..., 0] + 0.5) * self.resolution
        return np.stack([x, y], -1)


def _read_yaml(path: Path) -> dict:
    import yaml

    try:
        text = path.read_text()
    except OSError as e:
        raise FloorPlanError(f"{path}: cannot read ({e})") from e
    try:
        spec = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise FloorPlanError(f"{path}: invalid YAML ({e})") from e
    if not isinstance(spec, dict):
        raise FloorPlanError(
            f"{path}: expected a mapping of map_server fields, got {type(spec).__name__}"
        )
    return spec


def _number(spec: dict, key: str, path: Path, default=None) -> float:
    if key not in spec:
        if default is None:
            raise FloorPlanError(f"{path}: required field '{key}' is missing")
        return float(default)
    value = spec[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise FloorPlanError(f"{path}: field '{key}' must be a finite number, got {value!r}")
    return float(value)


def load_map_server(
    yaml_path: str | os.PathLike,
    *,
    resolution: float | None = None,
    crop: tuple[float, float, float, float] | None = None,
    margin: float = 0.5,
    min_speck: int = 3,
    name: str | None = None,
) -> FloorPlan:
    """Reads a ROS map_server map (YAML + PGM/PNG), crops it and downsamples it.

    The thresholds follow map_server's trinary mode: with p the pixel value in [0, 255] and
    occ = (255 - p) / 255 (or p / 255 when ``negate``), a cell is a wall when occ > occupied_thresh,
    free when occ < free_thresh, unknown otherwise.

    Args:
      yaml_path: the map's YAML file (fields image, resolution, origin, negate, occupied_thresh,
        free_thresh; mode trinary or absent).
      resolution: target cell size in metres (>= the map's); None keeps the map's.
      crop: (x_min, y_min, x_max, y_max) in world metres; None crops to the free cells' bounding
        box plus ``margin``.
      margin: border kept around the free space when cropping automatically, metres.
      min_speck: wall components smaller than this many pixels (scan noise) are cleared.
      name: the plan's name (default: the YAML's folder name, or its stem).

    Returns:
      The FloorPlan. Raises FloorPlanError naming the file and field for malformed input.
    """
    from PIL import Image, UnidentifiedImageError

    yaml_path = Path(yaml_path)
    spec = _read_yaml(yaml_path)
    if "image" not in spec or not isinstance(spec["image"], str):
        raise FloorPlanError(f"{yaml_path}: required field 'image' (a file name) is missing")
    map_res = _number(spec, "resolution", yaml_path)
    if map_res <= 0:
        raise FloorPlanError(f"{yaml_path}: field 'resolution' must be positive, got {map_res}")
    origin = spec.get("origin")
    if (
        not isinstance(origin, (list, tuple))
        or len(origin) != 3
        or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in origin)
    ):
        raise FloorPlanError(f"{yaml_path}: field 'origin' must be [x, y, yaw], got {origin!r}")
    negate = spec.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise FloorPlanError(f"{yaml_path}: field 'negate' must be 0 or 1, got {negate!r}")
    occ_t = _number(spec, "occupied_thresh", yaml_path, 0.65)
    free_t = _number(spec, "free_thresh", yaml_path, 0.196)
    if not 0.0 <= free_t < occ_t <= 1.0:
        raise FloorPlanError(
            f"{yaml_path}: need 0 <= free_thresh < occupied_thresh <= 1, got {free_t}, {occ_t}"
        )
    mode = spec.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        raise FloorPlanError(
            f"{yaml_path}: field 'mode' must be trinary, scale or raw, got {mode!r}"
        )
    image_path = Path(spec["image"])
    if not image_path.is_absolute():
        image_path = yaml_path.parent / image_path
    try:
        with Image.open(image_path) as img:
            pix = np.asarray(img.convert("L"), np.float64)
    except FileNotFoundError as e:
        raise FloorPlanError(
            f"{yaml_path}: field 'image' names {image_path}, which does not exist"
        ) from e
    except (UnidentifiedImageError, OSError) as e:
        raise FloorPlanError(f"{image_path}: not a readable image ({e})") from e
    occ = pix / 255.0 if negate else (255.0 - pix) / 255.0
    cells = np.full(pix.shape, UNKNOWN, np.uint8)
    cells[occ > occ_t] = WALL
    cells[occ < free_t] = FREE
    cells = cells[::-1].copy()  # image rows run north to south
    plan = FloorPlan(
        cells=_clear_specks(cells, min_speck),
        resolution=map_res,
        origin=(float(origin[0]), float(origin[1])),
        name=name or (yaml_path.parent.name if yaml_path.stem == "map" else yaml_path.stem),
        origin_yaw=float(origin[2]),
    )
    plan = crop_plan(plan, crop, margin)
    if resolution is not None:
        plan = downsample(plan, resolution)
    return plan


def _clear_specks(cells: np.ndarray, min_speck: int) -> np.ndarray:
    """Clears 8-connected wall components smaller than ``min_speck`` cells (scan noise)."""
    if min_speck <= 1:
        return cells
    from scipy import ndimage

    labels, n = ndimage.label(cells == WALL, structure=np.ones((3, 3)))
    if n == 0:
        return cells
    sizes = np.bincount(labels.ravel())
    small = (sizes < min_speck) & (np.arange(n + 1) > 0)
    out = cells.copy()
    out[small[labels]] = FREE
    return out


def crop_plan(
    plan: FloorPlan, crop: tuple[float, float, float, float] | None = None, margin: float = 0.5
) -> FloorPlan:
    """Crops to ``crop`` (x_min, y_min, x_max, y_max) metres, or to the free space + margin."""
    h, w = plan.shape
    if crop is None:
        rows, cols = np.nonzero(plan.free)
        pad = int(math.ceil(margin / plan.resolution))
        r0, r1 = max(rows.min() - pad, 0), min(rows.max() + pad + 1, h)
        c0, c1 = max(cols.min() - pad, 0), min(cols.max() + pad + 1, w)
    else:
        x0, y0, x1, y1 = crop
        if not (x1 > x0 and y1 > y0):
            raise FloorPlanError(
                f"{plan.name}: crop must be (x_min, y_min, x_max, y_max), got {crop}"
            )
        (r0, c0), (r1, c1) = plan.cell_of(np.array([[x0, y0], [x1, y1]]))
        r0, c0, r1, c1 = max(r0, 0), max(c0, 0), min(r1 + 1, h), min(c1 + 1, w)
        if r1 - r0 < 3 or c1 - c0 < 3:
            raise FloorPlanError(f"{plan.name}: crop {crop} leaves less than 3x3 cells of the map")
    ox = plan.origin[0] + c0 * plan.resolution
    oy = plan.origin[1] + r0 * plan.resolution
    rooms = None if plan.rooms is None else plan.rooms[r0:r1, c0:c1]
    return dataclasses.replace(plan, cells=plan.cells[r0:r1, c0:c1], origin=(ox, oy), rooms=rooms)


def downsample(plan: FloorPlan, resolution: float) -> FloorPlan:
    """Coarsens the grid by the integer factor nearest to ``resolution`` / the map's (within 5%):
    a block is a wall if any cell in it is a wall, else free if most of it is free, else unknown.
    The result's resolution is that factor times the map's."""
    factor = resolution / plan.resolution
    if factor < 1 - 1e-6:
        raise FloorPlanError(
            f"{plan.name}: target resolution {resolution} m is finer than the map's "
            f"{plan.resolution} m (only downsampling is supported)"
        )
    k = int(round(factor))
    if abs(k - factor) > 0.05 * factor:
        raise FloorPlanError(
            f"{plan.name}: target resolution {resolution} m must be close to an integer multiple "
            f"of the map's {plan.resolution} m"
        )
    if k == 1:
        return plan
    h, w = plan.shape
    hh, ww = -(-h // k) * k, -(-w // k) * k
    cells = np.full((hh, ww), UNKNOWN, np.uint8)
    cells[:h, :w] = plan.cells
    blocks = cells.reshape(hh // k, k, ww // k, k)
    wall = (blocks == WALL).any(axis=(1, 3))
    free = (blocks == FREE).mean(axis=(1, 3)) > 0.5
    out = np.where(wall, WALL, np.where(free, FREE, UNKNOWN)).astype(np.uint8)
    return dataclasses.replace(plan, cells=out, resolution=plan.resolution * k, rooms=None)


def parse_text_grid(
    text: str, resolution: float = 0.25, name: str = "grid", source: str = "<text>"
) -> FloorPlan:
    """Parses a plain text grid: ``#`` wall, ``.`` or space free, ``?`` unknown; first line north.

    Raises FloorPlanError naming ``source`` and the line of the first bad character or ragged row.
    """
    lines = [ln.rstrip("\n") for ln in text.splitlines()]
    while lines and not lines[-1].strip():
        lines.pop()
    while lines and not lines[0].strip():
        lines.pop(0)
    if not lines:
        raise FloorPlanError(f"{source}: empty grid")
    width = max(len(ln) for ln in lines)
    codes = {"#": WALL, ".": FREE, " ": FREE, "?": UNKNOWN}
    cells = np.full((len(lines), width), WALL, np.uint8)
    for i, ln in enumerate(lines):
        if len(ln) != width:
            raise FloorPlanError(
                f"{source}: line {i + 1} has {len(ln)} characters, expected {width}"
            )
        for j, ch in enumerate(ln):
            if ch not in codes:
                raise FloorPlanError(
                    f"{source}: line {i + 1}, column {j + 1}: unknown character {ch!r} "
                    "(use '#' wall, '.' free, '?' unknown)"
                )
            cells[i, j] = codes[ch]
    try:
        return FloorPlan(cells=cells[::-1].copy(), resolution=resolution, name=name)
    except FloorPlanError as e:
        raise FloorPlanError(f"{source}: {e}") from e


def load_text_grid(path: str | os.PathLike, resolution: float = 0.25) -> FloorPlan:
    """Reads a text grid file (see :func:`parse_text_grid`)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise FloorPlanError(f"{path}: cannot read ({e})") from e
    return parse_text_grid(text, resolution, name=path.stem, source=str(path))


def to_text_grid(plan: FloorPlan) -> str:
    """The inverse of :func:`parse_text_grid` (rooms are dropped)."""
    chars = np.array([".", "#", "?"])[plan.cells[::-1]]
    return "\n".join("".join(row) for row in chars) + "\n"
