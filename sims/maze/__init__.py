"""The maze world: pure-JAX grid mazes with a top-down camera (thesis 4.3.1)."""

from sims.maze.env import ACTION_NAMES, STOP, MazeState, MazeWorld
from sims.maze.explore import ExploreConfig
from sims.maze.layout import Layout, MazeLayoutError, load, official_split, parse, shipped_names

__all__ = [
    "ACTION_NAMES",
    "STOP",
    "ExploreConfig",
    "Layout",
    "MazeLayoutError",
    "MazeState",
    "MazeWorld",
    "load",
    "official_split",
    "parse",
    "shipped_names",
]
