"""The worlds: pure-JAX mazes (``sims.maze``), MJX indoor scenes (``sims.indoor``) and Duckietown
roads (``sims.duckietown``). Importing this package imports no simulator: each world is imported
on its own, so the maze runs without MuJoCo."""
