"""Duckietown tile maps in their own YAML format: ``tiles`` (a grid of ``kind/orientation``),
``objects``, ``tile_size`` and the optional ``version``, ``start_tile`` and ``start_pose``.

Conventions (gym-duckietown's and duckietown-world's): row 0 of ``tiles`` is the north edge of
the map, column 0 the west edge; an orientation letter (N, E, S, W) is the heading of a robot
entering the tile in its reference lane, so ``curve_left/S`` is entered heading south and turns
left (east): it opens to the north and east sides. World frame here: x east, y north, metres,
the map's south-west corner at the origin; tile (i, j) of duckietown-world is column i, row j
counted from the south.

Objects come in the four placements of the official collection:

- ``pos: [x, z]`` (tile units along the columns and down the rows) and ``rotate`` (degrees,
  counter-clockwise from above), as gym-duckietown places them;
- ``place: {tile: [i, j], relative: {~SE2Transform: {p: [x, y], theta_deg}}}``: metres from the
  centre of tile (i, j);
- ``pose: {~SE2Transform: {p: [x, y], theta_deg}}``: metres in the world frame;
- ``attach: {tile: [i, j], slot: k}``: one of the eight sign slots around the corner (i, j) of
  the tile grid (duckietown-world's slot offsets), heading from a ``pose``'s ``theta_deg`` when
  one comes along, else from ``rotate``.

``objects`` may be a mapping (name -> object) or a list. An unknown object kind loads as a
generic box with a ``MapWarning``; an oriented tile written without its orientation (some ETH and
TTIC maps) gets the one its neighbours imply, with a warning. Anything else malformed raises
``MapError`` naming the file and the tile or object.

``load_map`` finds a map by file path, by name among the maps shipped in ``maps/``, or by name in
the folders of the ``O4A_DUCKIETOWN_MAPS`` environment variable (``os.pathsep``-separated; point
it at duckietown-world's ``data/gd1/maps`` to use the official collection).
"""

from __future__ import annotations

import dataclasses
import math
import os
import warnings
from pathlib import Path

import numpy as np
import yaml

MAPS_DIR = Path(__file__).resolve().parent / "maps"
MAPS_ENV = "O4A_DUCKIETOWN_MAPS"

ROAD_KINDS = ("straight", "curve_left", "curve_right", "3way_left", "3way_right", "4way")
INTERSECTION_KINDS = ("3way_left", "3way_right", "4way")
OFFROAD_KINDS = ("asphalt", "floor", "grass", "empty", "calibration_tile")
TILE_KINDS = ROAD_KINDS + OFFROAD_KINDS
# kinds whose layout depends on the orientation (4way and off-road tiles are symmetric)
ORIENTED_KINDS = ("straight", "curve_left", "curve_right", "3way_left", "3way_right")
ORIENTATIONS = ("N", "E", "S", "W")
HEADINGS = {"N": (0, 1), "E": (1, 0), "S": (0, -1), "W": (-1, 0)}  # world (x, y) unit vectors

# object families (every kind of the official collection; sign_* kinds fold into "sign")
OBJECT_FAMILIES = (
    "duckie",
    "duckiebot",
    "cone",
    "barrier",
    "sign",
    "trafficlight",
    "tree",
    "house",
    "building",
    "bus",
    "truck",
    "floor_tag",
    "checkerboard",
    "watchtower",
)
GENERIC = "generic"  # the family of unknown kinds: a plain box

TOP_LEVEL_KEYS = ("tiles", "objects", "tile_size", "version", "start_tile", "start_pose")
DEFAULT_TILE_SIZE = 0.585

# duckietown-world's sign slots: offsets (tile units) from a corner of the tile grid
_SLOT_LONG, _SLOT_SHORT = 0.09, 0.035
SLOTS = {
    0: (_SLOT_LONG, _SLOT_SHORT),
    1: (_SLOT_SHORT, _SLOT_LONG),
    2: (-_SLOT_SHORT, _SLOT_LONG),
    3: (-_SLOT_LONG, _SLOT_SHORT),
    4: (-_SLOT_LONG, -_SLOT_SHORT),
    5: (-_SLOT_SHORT, -_SLOT_LONG),
    6: (_SLOT_SHORT, -_SLOT_LONG),
    7: (_SLOT_LONG, -_SLOT_SHORT),
}


class MapError(ValueError):
    """A Duckietown map is malformed; the message names the file, tile or field."""


class MapWarning(UserWarning):
    """A Duckietown map uses something this world approximates (named in the message)."""


def object_family(kind: str) -> str:
    """The family of an object kind: ``sign_*`` -> "sign", unknown kinds -> "generic"."""
    if kind.startswith("sign"):
        return "sign"
    return kind if kind in OBJECT_FAMILIES else GENERIC


@dataclasses.dataclass(frozen=True)
class MapObject:
    """An object standing (or, for floor tags, lying) on the map.

    Attributes:
      name: its key in the YAML ``objects`` (``object<i>`` in a list).
      kind: its kind as written (``sign_stop``, ``floor_tag``, ...).
      x, y: centre in the world frame, metres.
      yaw: rotation counter-clockwise from above, radians.
      height: metres (None: the family's default).
      static: the YAML's ``static`` flag (recorded only).
      optional: the YAML's ``optional`` flag (recorded only).
      tag_id: the AprilTag id of a ``tag`` entry, or -1.
      tag_size: the tag's side, metres (0: none).
    """

    name: str
    kind: str
    x: float
    y: float
    yaw: float
    height: float | None
    static: bool = True
    optional: bool = False
    tag_id: int = -1
    tag_size: float = 0.0

    @property
    def family(self) -> str:
        return object_family(self.kind)


@dataclasses.dataclass(frozen=True)
class TileMap:
    """A parsed Duckietown map.

    Attributes:
      name: the map's name (file stem).
      kinds: (R, C) tile kinds, row 0 the north edge.
      orientations: (R, C) orientation letters ("" where none applies).
      tile_size: side of a tile, metres.
      objects: the objects.
      start_pose: (x, y, yaw) world start pose from ``start_tile`` / ``start_pose``, or None.
      version: the YAML's ``version`` (0 when absent).
    """

    name: str
    kinds: tuple[tuple[str, ...], ...]
    orientations: tuple[tuple[str, ...], ...]
    tile_size: float
    objects: tuple[MapObject, ...] = ()
    start_pose: tuple[float, float, float] | None = None
    version: int = 0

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

    @property
    def has_intersections(self) -> bool:
        return any(k in INTERSECTION_KINDS for row in self.kinds for k in row)


def _left(h):
    return (-h[1], h[0])


def _right(h):
    return (h[1], -h[0])


def tile_openings(kind: str, orientation: str) -> tuple[tuple[int, int], ...]:
    """Outward unit vectors of the road openings of a tile kind/orientation."""
    if kind not in ROAD_KINDS:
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
    if kind not in ORIENTED_KINDS:
        orient = ""  # symmetric tiles: an orientation letter changes nothing
    return kind, orient


def _infer_orientations(kinds, orients, src: str) -> list[list[str]]:
    """Fills in the orientation of oriented tiles written without one, from their neighbours.

    A candidate orientation must open towards every resolved neighbour that opens back, and
    towards no resolved neighbour that does not (off-road tiles and the map's edge count as
    resolved and closed). Tiles are resolved as long as one opening set remains; a tile left
    without a unique answer raises MapError.
    """
    rows, cols = len(kinds), len(kinds[0])
    orients = [list(r) for r in orients]
    todo = {(r, c) for r in range(rows) for c in range(cols) if kinds[r][c] in ORIENTED_KINDS}
    todo = {(r, c) for r, c in todo if not orients[r][c]}
    if not todo:
        return orients

    def neighbour_state(r, c, d):
        """+1 opens back towards (r, c), -1 closed, 0 unresolved."""
        nr, nc = r - d[1], c + d[0]
        if not (0 <= nr < rows and 0 <= nc < cols):
            return -1
        if (nr, nc) in todo:
            return 0
        back = (-d[0], -d[1])
        return 1 if back in tile_openings(kinds[nr][nc], orients[nr][nc]) else -1

    changed = True
    while todo and changed:
        changed = False
        for r, c in sorted(todo):
            options = {}
            for o in ORIENTATIONS:
                opens = set(tile_openings(kinds[r][c], o))
                ok = True
                for d in HEADINGS.values():
                    state = neighbour_state(r, c, d)
                    if (state == 1 and d not in opens) or (state == -1 and d in opens):
                        ok = False
                        break
                if ok:
                    options.setdefault(frozenset(opens), o)
            if len(options) == 1:
                orients[r][c] = next(iter(options.values()))
                todo.discard((r, c))
                changed = True
                warnings.warn(
                    f"{src}: tile (row {r}, col {c}) {kinds[r][c]!r} has no orientation; "
                    f"using /{orients[r][c]}, the one its neighbours connect to",
                    MapWarning,
                    stacklevel=4,
                )
            elif not options:
                raise MapError(
                    f"{src}: tile (row {r}, col {c}) {kinds[r][c]!r} needs an orientation "
                    "(kind/N, /E, /S or /W): none connects to its neighbours"
                )
    if todo:
        r, c = min(todo)
        raise MapError(
            f"{src}: tile (row {r}, col {c}) {kinds[r][c]!r} needs an orientation "
            "(kind/N, /E, /S or /W): its neighbours leave it ambiguous"
        )
    return orients


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MapError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _pair(value, where: str, integer: bool = False) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) < 2:
        raise MapError(f"{where}: expected a pair [a, b], got {value!r}")
    a, b = (_number(v, where) for v in value[:2])
    if integer and (a != int(a) or b != int(b)):
        raise MapError(f"{where}: expected integer tile coordinates, got {value!r}")
    return a, b


def _se2(desc, where: str) -> tuple[float, float, float, bool]:
    """(x, y, theta radians, has_p) of a ``{~SE2Transform: {p, theta_deg}}`` entry."""
    if isinstance(desc, dict) and "~SE2Transform" in desc:
        desc = desc["~SE2Transform"]
    if not isinstance(desc, dict):
        raise MapError(f"{where}: expected an SE2Transform mapping {{p, theta_deg}}, got {desc!r}")
    has_p = "p" in desc
    x, y = _pair(desc["p"], f"{where}.p") if has_p else (0.0, 0.0)
    theta = math.radians(_number(desc.get("theta_deg", 0.0), f"{where}.theta_deg"))
    return x, y, theta, has_p


def _tag(obj: dict, where: str) -> tuple[int, float]:
    tag = obj.get("tag")
    if tag is None:
        return -1, 0.0
    if isinstance(tag, dict) and "~TagInstance" in tag:
        tag = tag["~TagInstance"]
    if not isinstance(tag, dict):
        raise MapError(f"{where}: 'tag' must be a mapping {{tag_id, size, family}}, got {tag!r}")
    tag_id = int(_number(tag.get("tag_id", -1), f"{where}: tag.tag_id"))
    size = _number(tag.get("size", 0.08), f"{where}: tag.size")
    if size <= 0:
        raise MapError(f"{where}: tag.size must be positive, got {size}")
    return tag_id, size


def _place_object(obj: dict, where: str, rows: int, cols: int, size: float):
    """(x, y, yaw) in the world frame of an object in any of the four placements."""
    rotate = math.radians(_number(obj.get("rotate", 0.0), f"{where}: rotate"))

    def check_tile(i, j, key):
        if not (0 <= i <= cols and 0 <= j <= rows):
            raise MapError(
                f"{where}: {key}.tile [{int(i)}, {int(j)}] is outside the {cols}x{rows} "
                "(columns x rows) map"
            )

    if "pos" in obj:
        pos = obj["pos"]
        if not isinstance(pos, list) or len(pos) not in (2, 3):
            raise MapError(f"{where}: 'pos' must be [x, z] in tile units, got {pos!r}")
        px, pz = (_number(v, f"{where}: pos") for v in pos[:2])
        return px * size, (rows - pz) * size, rotate
    if "place" in obj:
        place = obj["place"]
        if not isinstance(place, dict) or "tile" not in place:
            raise MapError(f"{where}: 'place' must be {{tile: [i, j], relative: SE2Transform}}")
        i, j = _pair(place["tile"], f"{where}: place.tile", integer=True)
        check_tile(i, j, "place")
        dx, dy, theta, _ = _se2(place.get("relative", {}), f"{where}: place.relative")
        return (i + 0.5) * size + dx, (j + 0.5) * size + dy, theta
    if "attach" in obj:
        attach = obj["attach"]
        if not isinstance(attach, dict) or "tile" not in attach or "slot" not in attach:
            raise MapError(f"{where}: 'attach' must be {{tile: [i, j], slot: 0..7}}")
        i, j = _pair(attach["tile"], f"{where}: attach.tile", integer=True)
        check_tile(i, j, "attach")
        slot = attach["slot"]
        if isinstance(slot, str) and slot.isdigit():
            slot = int(slot)
        if slot not in SLOTS:
            raise MapError(f"{where}: attach.slot must be 0..7, got {slot!r}")
        sx, sy = SLOTS[slot]
        yaw = rotate
        if "pose" in obj:
            _, _, yaw, _ = _se2(obj["pose"], f"{where}: pose")
        return (i + sx) * size, (j + sy) * size, yaw
    if "pose" in obj:
        x, y, theta, has_p = _se2(obj["pose"], f"{where}: pose")
        if not has_p:
            raise MapError(f"{where}: 'pose' needs a position p: [x, y] (metres)")
        return x, y, theta
    raise MapError(f"{where}: no placement: give 'pos', 'place', 'pose' or 'attach'")


def _parse_objects(raw, src: str, rows: int, cols: int, size: float) -> list[MapObject]:
    if raw is None:
        return []
    if isinstance(raw, list):
        raw = {f"object{i}": o for i, o in enumerate(raw)}
    if not isinstance(raw, dict):
        raise MapError(f"{src}: 'objects' must be a mapping of name -> object, or a list")
    objects = []
    for key, obj in raw.items():
        where = f"{src}: object {key!r}"
        if not isinstance(obj, dict):
            raise MapError(f"{where}: must be a mapping with a kind and a placement")
        kind = obj.get("kind")
        if not isinstance(kind, str) or not kind.strip():
            raise MapError(f"{where}: 'kind' must be a non-empty string, got {kind!r}")
        kind = kind.strip()
        if object_family(kind) == GENERIC:
            warnings.warn(
                f"{where}: unknown object kind {kind!r}; drawn as a generic box "
                f"(known: {OBJECT_FAMILIES}, sign_*)",
                MapWarning,
                stacklevel=3,
            )
        x, y, yaw = _place_object(obj, where, rows, cols, size)
        height = obj.get("height")
        if height is not None:
            height = _number(height, f"{where}: height")
            if height <= 0:
                raise MapError(f"{where}: height must be positive, got {height}")
        tag_id, tag_size = _tag(obj, where)
        objects.append(
            MapObject(
                name=str(key),
                kind=kind,
                x=x,
                y=y,
                yaw=yaw,
                height=height,
                static=bool(obj.get("static", True)),
                optional=bool(obj.get("optional", False)),
                tag_id=tag_id,
                tag_size=tag_size,
            )
        )
    return objects


def _start_pose(doc: dict, src: str, rows: int, cols: int, size: float):
    """gym-duckietown's ``start_tile`` [col, row] + ``start_pose`` [[x, y, z], angle]:
    metres from the tile's north-west corner (x east, z south), angle counter-clockwise."""
    if "start_tile" not in doc and "start_pose" not in doc:
        return None
    tile = doc.get("start_tile")
    if tile is None:
        raise MapError(f"{src}: start_pose needs a start_tile [column, row]")
    c, r = _pair(tile, f"{src}: start_tile", integer=True)
    if not (0 <= c < cols and 0 <= r < rows):  # gym-duckietown ignores such a start too
        warnings.warn(
            f"{src}: start_tile {tile!r} [column, row] is outside the {cols}x{rows} map; ignored",
            MapWarning,
            stacklevel=3,
        )
        return None
    pose = doc.get("start_pose")
    if pose is None:  # the tile's centre, heading east
        return ((c + 0.5) * size, (rows - r - 0.5) * size, 0.0)
    if not (isinstance(pose, list) and len(pose) == 2 and isinstance(pose[0], list)):
        raise MapError(f"{src}: start_pose must be [[x, y, z], angle], got {pose!r}")
    if len(pose[0]) != 3:
        raise MapError(f"{src}: start_pose position must be [x, y, z], got {pose[0]!r}")
    px, _, pz = (_number(v, f"{src}: start_pose") for v in pose[0])
    angle = _number(pose[1], f"{src}: start_pose angle")
    return (c * size + px, (rows - r) * size - pz, angle)


def parse_map(doc: dict, name: str = "map", source: str | None = None) -> TileMap:
    """Validates a loaded YAML document and returns the map.

    Args:
      doc: the YAML document (``tiles``, optional ``objects``, ``tile_size``, ...).
      name: the map's name.
      source: the file it came from, for messages.

    Raises:
      MapError: naming the file and the offending tile (row, column), object or field.
    """
    src = source or name
    if not isinstance(doc, dict):
        raise MapError(f"{src}: the map must be a YAML mapping with 'tiles', got {type(doc)}")
    unknown = sorted(set(doc) - set(TOP_LEVEL_KEYS), key=str)
    if unknown:
        warnings.warn(f"{src}: ignoring unknown top-level keys {unknown}", MapWarning, stacklevel=2)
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
    orients = _infer_orientations(kinds, orients, src)
    tile_size = _number(doc.get("tile_size", DEFAULT_TILE_SIZE), f"{src}: tile_size")
    if tile_size <= 0:
        raise MapError(f"{src}: tile_size must be positive, got {tile_size}")
    version = doc.get("version", 0)
    if isinstance(version, bool) or not isinstance(version, int):
        raise MapError(f"{src}: version must be an integer, got {version!r}")
    rows = len(tiles)
    objects = _parse_objects(doc.get("objects"), src, rows, width, tile_size)
    start = _start_pose(doc, src, rows, width, tile_size)
    return TileMap(
        name,
        tuple(kinds),
        tuple(tuple(r) for r in orients),
        tile_size,
        tuple(objects),
        start_pose=start,
        version=version,
    )


def connection_problems(tmap: TileMap) -> list[str]:
    """Every road opening that meets no road opening back (the map's edge, an off-road tile or
    a tile that does not connect), as messages naming the tiles."""
    rows, cols = tmap.shape
    problems = []
    for r in range(rows):
        for c in range(cols):
            desc = f"{tmap.kinds[r][c]}/{tmap.orientations[r][c]}".rstrip("/")
            for dx, dy in tmap.openings(r, c):
                nr, nc = r - dy, c + dx
                if not (0 <= nr < rows and 0 <= nc < cols):
                    problems.append(
                        f"{tmap.name}: tile (row {r}, col {c}) {desc} opens off the edge of the map"
                    )
                elif (-dx, -dy) not in tmap.openings(nr, nc):
                    other = f"{tmap.kinds[nr][nc]}/{tmap.orientations[nr][nc]}".rstrip("/")
                    problems.append(
                        f"{tmap.name}: tile (row {r}, col {c}) {desc} opens towards tile "
                        f"(row {nr}, col {nc}) {other}, which does not connect back"
                    )
    return problems


def check_connections(tmap: TileMap, src: str | None = None) -> None:
    """Raises MapError unless every road opening meets a road tile that opens back."""
    problems = connection_problems(tmap)
    if problems:
        raise MapError(problems[0] if src is None else problems[0].replace(tmap.name, src, 1))


def collection_dirs() -> tuple[Path, ...]:
    """The folders named by ``O4A_DUCKIETOWN_MAPS`` that exist."""
    text = os.environ.get(MAPS_ENV, "")
    return tuple(Path(p) for p in text.split(os.pathsep) if p and Path(p).is_dir())


def map_names() -> tuple[str, ...]:
    """Names ``load_map`` finds: the shipped maps and those of ``O4A_DUCKIETOWN_MAPS``."""
    names = {p.stem for p in MAPS_DIR.glob("*.yaml")}
    for d in collection_dirs():
        names.update(p.stem for p in d.glob("*.yaml"))
    return tuple(sorted(names))


def find_map(name_or_path: str | os.PathLike) -> Path:
    """The YAML file of a map name or path (see ``load_map``)."""
    text = str(name_or_path)
    path = Path(text)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise FileNotFoundError(f"no Duckietown map file {path}")
        return path
    for folder in (MAPS_DIR,) + collection_dirs():
        candidate = folder / f"{text}.yaml"
        if candidate.is_file():
            return candidate
    hint = (
        f"; set {MAPS_ENV} to a folder of maps (duckietown-world's data/gd1/maps) for the "
        "official collection"
        if not collection_dirs()
        else ""
    )
    raise FileNotFoundError(f"no Duckietown map {text!r} (known maps: {list(map_names())}){hint}")


def load_map(name_or_path: str | os.PathLike) -> TileMap:
    """A map by YAML path, or by name (shipped ``maps/NAME.yaml``, then ``O4A_DUCKIETOWN_MAPS``).

    Raises:
      FileNotFoundError: no such map (the message lists the known names).
      MapError: the file is malformed (the message names the file and the tile or object).
    """
    path = find_map(name_or_path)
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise MapError(f"{path}: not valid YAML: {e}") from e
    return parse_map(doc, name=path.stem, source=str(path))


def shipped_maps() -> tuple[str, ...]:
    """Names of the maps shipped in ``sims/duckietown/maps``."""
    return tuple(sorted(p.stem for p in MAPS_DIR.glob("*.yaml")))
