"""Maze layouts: text grids (``#`` wall, ``.`` free) and the shipped One-4-All mazes."""

from __future__ import annotations

import dataclasses
import json
import os
from importlib import resources
from pathlib import Path

import numpy as np

WALL, FREE = "#", "."
# Characters some layout files use for marked free cells (start, goal, agent) in mazelab.
_FREE_ALIASES = {"S", "G", "A", " "}


class MazeLayoutError(ValueError):
    """A layout file that is not a valid maze."""


@dataclasses.dataclass(frozen=True)
class Layout:
    """A maze layout.

    Attributes:
      name: the layout's name (file stem).
      walls: (rows, cols) bool, True where there is a wall.
      source: where it came from (a file path or ``"<string>"``).
    """

    name: str
    walls: np.ndarray
    source: str = "<string>"

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.walls.shape)

    @property
    def free_cells(self) -> np.ndarray:
        """(F, 2) int32 (row, col) of every free cell, row-major."""
        return np.argwhere(~self.walls).astype(np.int32)

    def to_text(self) -> str:
        return "\n".join("".join(WALL if w else FREE for w in row) for row in self.walls) + "\n"


def parse(text: str, name: str = "maze", source: str = "<string>") -> Layout:
    """Parses a text grid, raising MazeLayoutError that names the source and line."""
    lines = [ln.rstrip("\r\n") for ln in text.splitlines()]
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise MazeLayoutError(f"{source}: empty layout")
    width = len(lines[0])
    rows = []
    for lineno, line in enumerate(lines, start=1):
        if len(line) != width:
            raise MazeLayoutError(
                f"{source}:{lineno}: row has {len(line)} cells, the first row has {width} "
                "(layouts must be rectangular)"
            )
        row = []
        for col, ch in enumerate(line, start=1):
            if ch == WALL:
                row.append(True)
            elif ch == FREE or ch in _FREE_ALIASES:
                row.append(False)
            else:
                raise MazeLayoutError(
                    f"{source}:{lineno}:{col}: unknown character {ch!r} "
                    f"(expected {WALL!r} for a wall or {FREE!r} for a free cell)"
                )
        rows.append(row)
    walls = np.asarray(rows, bool)
    if walls.all():
        raise MazeLayoutError(f"{source}: the layout has no free cell")
    return Layout(name=name, walls=walls, source=source)


def load(path: str | os.PathLike) -> Layout:
    """Loads a layout from a text-grid file, or a shipped layout by name (e.g. ``"omaze"``)."""
    p = Path(path)
    if not p.suffix and not p.exists() and str(path) in shipped_names():
        return load_shipped(str(path))
    if not p.is_file():
        raise FileNotFoundError(f"{p}: maze layout file not found")
    return parse(p.read_text(), name=p.stem, source=str(p))


def _layouts_dir():
    return resources.files("sims.maze") / "layouts"


def shipped_names() -> list[str]:
    """Names of the layouts shipped with the package."""
    return sorted(f.name[:-4] for f in _layouts_dir().iterdir() if f.name.endswith(".txt"))


def load_shipped(name: str) -> Layout:
    """Loads a layout shipped in ``sims/maze/layouts``."""
    f = _layouts_dir() / f"{name}.txt"
    if not f.is_file():
        raise FileNotFoundError(f"no shipped maze named {name!r}; known: {shipped_names()}")
    return parse(f.read_text(), name=name, source=f"sims/maze/layouts/{name}.txt")


def official_split() -> dict[str, list[str]]:
    """The One-4-All split: ``{"train": [9 names], "val": [3], "test": [3]}``."""
    index = json.loads((_layouts_dir() / "index.json").read_text())
    split: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    for name, entry in index.items():
        if entry.get("o4a_split") in split:
            split[entry["o4a_split"]].append(name)
    return split
