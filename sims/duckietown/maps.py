"""Duckietown tile maps in their own YAML format: a ``tiles`` grid of ``kind/orientation``,
``objects`` and ``tile_size``.

Conventions (those of gym-duckietown and duckietown-world): row 0 of ``tiles`` is the north edge
of the map, column 0 the west edge; an orientation letter (N, E, S, W) is the heading of a robot
entering the tile in its reference lane, so ``curve_left/S`` is entered heading south and turns
left (east): it opens to the north and east sides. Object positions ``pos: [x, z]`` are in tile
units along the columns (x) and down the rows (z); ``rotate`` is a yaw in degrees, counter-
clockwise seen from above. World frame here: x east, y north, metres, the map's south-west
corner at the origin.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np
import yaml

MAPS_DIR = Path(__file__).resolve().parent / "maps"

ROAD_KINDS = ("straight", "curve_left", "curve_right", "3way_left", "3way_right", "4way")
OFFROAD_KINDS = ("asphalt", "floor", "grass", "empty")
TILE_KINDS = ROAD_KINDS + OFFROAD_KINDS
# kinds whose layout depends on the orientation (4way and off-road tiles are symmetric)
ORIENTED_KINDS = ("straight", "curve_left", "curve_right", "3way_left", "3way_right")
ORIENTATIONS = ("N", "E", "S", "W")
HEADINGS = {"N": (0, 1), "E": (1, 0), "S": (0, -1), "W": (-1, 0)}  # world (x, y) unit vectors

OBJECT_KINDS = (
    "duckie",
    "duckiebot",
    "cone",
    "barrier",
    "sign",  # any kind starting with "sign" (sign_stop, sign_left_T_intersect, ...)
    "trafficlight",
    "tree",
    "house",
    "building",
    "bus",
    "truck",
)


class MapError(ValueError):
    """A Duckietown map is malformed; the message names the file, tile or field."""


@dataclasses.dataclass(frozen=True)
class MapObject:
    """An object standing on the map.

    Attributes:
      name: its key in the YAML ``objects``.
      kind: its kind (``sign_*`` kinds are kept as written).
      x, y: centre in the world frame, metres.
      yaw: rotation counter-clockwise from above, radians.
      height: metres (the kind's default when the YAML gives none).
      static: the YAML's ``static`` flag (recorded only).
    """

    name: str
    kind: str
    x: float
    y: float
    yaw: float
    height: float | None
    static: bool = True

    @property
    def family(self) -> str:
        """The kind with all ``sign_*`` kinds folded into "sign"."""
        return "sign" if self.kind.startswith("sign") else self.kind


@dataclasses.dataclass(frozen=True)
class TileMap:
    """A parsed Duckietown map.

    Attributes:
      name: the map's name (file stem).
      kinds: (R, C) tile kinds, row 0 the north edge.
      orientations: (R, C) orientation letters ("" where none is given).
      tile_size: side of a tile, metres.
      objects: the objects.
    """

    name: str
    kinds: tuple[tuple[str, ...], ...]
    orientations: tuple[tuple[str, ...], ...]
    tile_size: float
    objects: tuple[MapObject, ...] = ()

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.kinds), len(self.kinds[0])

    @property
    def extent(self) -> tuple[float, float]:
        """(width east-west, height north-south) of the map, metres."""
        rows, cols = self.shape
        return cols * self.tile_size, rows * self.tile_size

    def tile_centre(self, row: int, col: int) -> np.ndarray:
        """(2,) world (x, y) of the centre of tile (row, col), metres."""
        rows, _ = self.shape
        return np.array([(col + 0.5) * self.tile_size, (rows - row - 0.5) * self.tile_size])

    def tile_of(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of the tile holding world point (x, y) (may lie outside the map)."""
        rows, _ = self.shape
        return rows - 1 - int(math.floor(y / self.tile_size)), int(math.floor(x / self.tile_size))

    def openings(self, row: int, col: int) -> tuple[tuple[int, int], ...]:
        """World unit vectors (dx, dy) of the sides through which the road leaves the tile."""
        return tile_openings(self.kinds[row][col], self.orientations[row][col])


def _left(h):
    return (-h[1], h[0])


def _right(h):
    return (h[1], -h[0])


def tile_openings(kind: str, orientation: str) -> tuple[tuple[int, int], ...]:
    """Outward unit vectors of the road openings of a tile kind/orientation."""
    if kind in OFFROAD_KINDS:
        return ()
    if kind == "4way":
        return tuple(HEADINGS[o] for o in ORIENTATIONS)
    h = HEADINGS[orientation]
    back = (-h[0], -h[1])
    if kind == "straight":
        return (back, h)
    if kind == "curve_left":
        return (back, _left(h))
    if kind == "curve_right":
        return (back, _right(h))
    if kind == "3way_left":
        return (back, h, _left(h))
    return (back, h, _right(h))  # 3way_right


def _parse_tile(text, where: str) -> tuple[str, str]:
    if not isinstance(text, str) or not text.strip():
        raise MapError(
            f"{where}: a tile must be a string 'kind' or 'kind/orientation', got {text!r}"
        )
    parts = text.strip().split("/")
    if len(parts) > 2:
        raise MapError(f"{where}: tile {text!r} has more than one '/'")
    kind = parts[0].strip()
    orient = parts[1].strip() if len(parts) == 2 else ""
    if kind not in TILE_KINDS:
        raise MapError(f"{where}: unknown tile kind {kind!r} in {text!r} (known: {TILE_KINDS})")
    if orient and orient not in ORIENTATIONS:
        raise MapError(f"{where}: bad orientation {orient!r} in {text!r} (one of {ORIENTATIONS})")
    if kind in ORIENTED_KINDS and not orient:
        raise MapError(f"{where}: tile {text!r} needs an orientation (kind/N, /E, /S or /W)")
    return kind, orient


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MapError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def parse_map(doc: dict, name: str = "map", source: str | None = None) -> TileMap:
    """Validates a loaded YAML document and returns the map.

    Args:
      doc: the YAML document (``tiles``, optional ``objects``, ``tile_size``).
      name: the map's name.
      source: the file it came from, for error messages.

    Raises:
      MapError: naming the file and the offending tile (row, column) or field.
    """
    src = source or name
    if not isinstance(doc, dict):
        raise MapError(f"{src}: the map must be a YAML mapping with 'tiles', got {type(doc)}")
    tiles = doc.get("tiles")
    if not isinstance(tiles, list) or not tiles or not all(isinstance(r, list) for r in tiles):
        raise MapError(f"{src}: 'tiles' must be a non-empty list of rows (lists)")
    width = len(tiles[0])
    if width == 0:
        raise MapError(f"{src}: tiles row 0 is empty")
    kinds, orients = [], []
    for r, row in enumerate(tiles):
        if len(row) != width:
            raise MapError(f"{src}: ragged tiles: row {r} has {len(row)} tiles, row 0 has {width}")
        parsed = [_parse_tile(t, f"{src}: tile (row {r}, col {c})") for c, t in enumerate(row)]
        kinds.append(tuple(k for k, _ in parsed))
        orients.append(tuple(o for _, o in parsed))
    tile_size = _number(doc.get("tile_size", 0.585), f"{src}: tile_size")
    if tile_size <= 0:
        raise MapError(f"{src}: tile_size must be positive, got {tile_size}")
    rows = len(tiles)
    objects = []
    raw_objects = doc.get("objects") or {}
    if isinstance(raw_objects, list):  # some maps list objects without names
        raw_objects = {f"object{i}": o for i, o in enumerate(raw_objects)}
    if not isinstance(raw_objects, dict):
        raise MapError(f"{src}: 'objects' must be a mapping of name -> object")
    for key, obj in raw_objects.items():
        where = f"{src}: object {key!r}"
        if not isinstance(obj, dict):
            raise MapError(f"{where}: must be a mapping with kind and pos")
        kind = obj.get("kind")
        if not isinstance(kind, str) or not (kind in OBJECT_KINDS or kind.startswith("sign")):
            raise MapError(f"{where}: unknown object kind {kind!r} (known: {OBJECT_KINDS})")
        pos = obj.get("pos")
        if not isinstance(pos, list) or len(pos) not in (2, 3):
            raise MapError(f"{where}: 'pos' must be [x, z] in tile units, got {pos!r}")
        px, pz = (_number(v, f"{where}: pos") for v in pos[:2])
        rotate = _number(obj.get("rotate", 0.0), f"{where}: rotate")
        height = obj.get("height")
        if height is not None:
            height = _number(height, f"{where}: height")
            if height <= 0:
                raise MapError(f"{where}: height must be positive, got {height}")
        objects.append(
            MapObject(
                name=str(key),
                kind=kind,
                x=px * tile_size,
                y=(rows - pz) * tile_size,
                yaw=math.radians(rotate),
                height=height,
                static=bool(obj.get("static", True)),
            )
        )
    return TileMap(name, tuple(kinds), tuple(orients), tile_size, tuple(objects))


def check_connections(tmap: TileMap, src: str | None = None) -> None:
    """Raises MapError unless every road opening meets a road tile that opens back (a road
    network without dead ends, which the closed-loop evaluation needs)."""
    src = src or tmap.name
    rows, cols = tmap.shape
    for r in range(rows):
        for c in range(cols):
            for dx, dy in tmap.openings(r, c):
                nr, nc = r - dy, c + dx
                desc = f"{tmap.kinds[r][c]}/{tmap.orientations[r][c]}".rstrip("/")
                if not (0 <= nr < rows and 0 <= nc < cols):
                    raise MapError(
                        f"{src}: tile (row {r}, col {c}) {desc} opens off the edge of the map"
                    )
                if (-dx, -dy) not in tmap.openings(nr, nc):
                    other = f"{tmap.kinds[nr][nc]}/{tmap.orientations[nr][nc]}".rstrip("/")
                    raise MapError(
                        f"{src}: tile (row {r}, col {c}) {desc} opens towards tile "
                        f"(row {nr}, col {nc}) {other}, which does not connect back"
                    )


def load_map(name_or_path: str | os.PathLike) -> TileMap:
    """A map by name (the shipped ``maps/NAME.yaml``) or from a YAML file.

    Raises:
      FileNotFoundError: no such map.
      MapError: the file is malformed (the message names the file and the tile or field).
    """
    text = str(name_or_path)
    path = Path(text)
    if not path.suffix and not path.exists():
        path = MAPS_DIR / f"{text}.yaml"
        if not path.is_file():
            shipped = sorted(p.stem for p in MAPS_DIR.glob("*.yaml"))
            raise FileNotFoundError(f"no Duckietown map {text!r} (shipped maps: {shipped})")
    if not path.is_file():
        raise FileNotFoundError(f"no Duckietown map file {path}")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise MapError(f"{path}: not valid YAML: {e}") from e
    return parse_map(doc, name=path.stem, source=str(path))


def shipped_maps() -> tuple[str, ...]:
    """Names of the maps shipped in ``sims/duckietown/maps``."""
    return tuple(sorted(p.stem for p in MAPS_DIR.glob("*.yaml")))
