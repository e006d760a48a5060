"""Experiment configs: frozen dataclasses, one per table of the thesis, with named presets."""

from __future__ import annotations

import dataclasses

from o4a_jax.baselines import GCBCConfig, SPTMConfig, ViNGConfig
from o4a_jax.navigate import NavigationConfig
from o4a_jax.nets import BackboneConfig, HeadsConfig
from o4a_jax.pipeline import O4AConfig
from o4a_jax.train import FitConfig, GeodesicConfig, LocalConfig, OptimConfig
from sims.maze.explore import ExploreConfig


@dataclasses.dataclass(frozen=True)
class MazeExperiment:
    """Table 4.1: O4A on the thesis's mazes (train 9 / val 3 / test 3).

    Attributes:
      o4a: the O4A pipeline's settings.
      explore: exploration data per maze (thesis: 5,000 observations, 50/50 split).
      episodes: evaluation episodes per test maze (thesis: 500).
      max_steps: the step cap of an episode (thesis: 250).
      image_size: the top-down camera's resolution (thesis: 64).
      seed: the run's seed.
    """

    o4a: O4AConfig = O4AConfig()
    explore: ExploreConfig = ExploreConfig()
    episodes: int = 500
    max_steps: int = 250
    image_size: int = 64
    seed: int = 0


def maze_paper() -> MazeExperiment:
    """The thesis's schedule (4.3.1.2): h + f-dagger 100k steps at batch 256, f 45k, p+ 10k.

    Command: ``o4a maze --preset paper --out runs/maze_paper`` (one GPU).
    Expected (thesis Table 4.1): SR 0.94, SPL 0.78 averaged over omaze, room, random_shape4.
    """
    return MazeExperiment(
        o4a=O4AConfig(
            backbone=BackboneConfig(compute_dtype="bfloat16"),
            heads=HeadsConfig(),
            local=LocalConfig(batch_size=256, margin_pos=1.0, margin_neg=2.0, negatives_temporal=1),
            local_fit=FitConfig(100_000, 1_000, 5_000, 5_000),
            dynamics_fit=FitConfig(45_000, 1_000, 5_000, 5_000),
            geodesic_fit=FitConfig(10_000, 1_000, 0, 5_000),
            optim=OptimConfig(5e-4),
            dynamics_batch_size=256,
            geodesic=GeodesicConfig(batch_size=256, input_noise=0.1),
            navigation=NavigationConfig(buffer_size=20, repulsor_radius=1.0, stop_threshold=0.5),
        ),
        explore=ExploreConfig(num_trajectories=10, steps_per_trajectory=500),
        episodes=500,
        max_steps=250,
    )


def maze_fast() -> MazeExperiment:
    """The paper preset's networks on a short schedule (one GPU).

    Each stage is one ``lax.scan`` (no host round trip inside a stage); h + f-dagger 4k steps at
    batch 256 in bfloat16, f 4k, p+ 3k; ``experiments.maze_sweep`` showed 1k-2k local steps fail.

    Command: ``o4a maze --preset fast --seeds 0 1 2`` (one GPU).
    Measured on one H200 (``experiments/results/maze_fast.md``): SR 0.998 +- 0.003, SPL 0.980 +-
    0.009 over 3 seeds (room 0.982 on seed 2); 243 s for 3 seeds, compilation included.
    """
    paper = maze_paper()
    o4a = dataclasses.replace(
        paper.o4a,
        local_fit=FitConfig(4_000, 4_000, 4_000, 4_000),
        dynamics_fit=FitConfig(4_000, 4_000, 4_000, 4_000),
        geodesic_fit=FitConfig(3_000, 3_000, 0, 3_000),
    )
    return dataclasses.replace(paper, o4a=o4a)


def maze_quick() -> MazeExperiment:
    """A CPU-sized run of the same pipeline: smaller networks, data and schedules.

    Command: ``o4a maze --out runs/maze_quick`` (the README's default, 2 CPU cores).
    Expected: under 10 minutes on 2 cores, SR >= 0.8 on the test trio (README has the table).
    """
    return MazeExperiment(
        o4a=O4AConfig(
            backbone=BackboneConfig(
                channels=(8, 8, 16, 16, 32, 32), hidden=(128, 128), code_dim=32
            ),
            heads=HeadsConfig((128,) * 3, (128,) * 3, (128,) * 5),
            local=LocalConfig(batch_size=32, negatives_temporal=1),
            local_fit=FitConfig(4_500, 100, 500, 500),
            dynamics_fit=FitConfig(2_000, 500, 1_000, 1_000),
            geodesic_fit=FitConfig(8_000, 1_000, 0, 2_000),
            dynamics_batch_size=256,
            dynamics_edges="chain",
            navigation=NavigationConfig(buffer_size=20, repulsor_radius=1.0, stop_threshold=0.5),
        ),
        explore=ExploreConfig(num_trajectories=4, steps_per_trajectory=500),
        episodes=500,
        max_steps=250,
    )


def maze_tiny() -> MazeExperiment:
    """For tests: a few steps of everything, to exercise the whole path in seconds."""
    return MazeExperiment(
        o4a=O4AConfig(
            backbone=BackboneConfig(channels=(4, 8), strides=(4, 2), hidden=(32,), code_dim=8),
            heads=HeadsConfig((32,), (32,), (32, 32)),
            local=LocalConfig(batch_size=8),
            local_fit=FitConfig(4, 2, 2, 2),
            dynamics_fit=FitConfig(4, 2, 2, 2),
            geodesic_fit=FitConfig(4, 2, 0, 2),
            dynamics_batch_size=16,
            geodesic=GeodesicConfig(batch_size=16),
            encode_batch=64,
        ),
        explore=ExploreConfig(num_trajectories=2, steps_per_trajectory=30),
        episodes=8,
        max_steps=10,
        image_size=32,
    )


def maze_learning_test() -> MazeExperiment:
    """For the end-to-end learning test: 8x8 mazes at 32 px, about a minute on 2 CPU cores."""
    return MazeExperiment(
        o4a=O4AConfig(
            backbone=BackboneConfig(
                channels=(8, 16, 16), strides=(2, 2, 1), hidden=(64,), code_dim=16
            ),
            heads=HeadsConfig((64,) * 3, (64,) * 3, (64,) * 5),
            local=LocalConfig(batch_size=16, negatives_temporal=1),
            local_fit=FitConfig(600, 100, 0, 0),
            dynamics_fit=FitConfig(800, 400, 0, 0),
            geodesic_fit=FitConfig(800, 400, 0, 0),
            dynamics_batch_size=128,
            geodesic=GeodesicConfig(batch_size=128),
            encode_batch=256,
        ),
        explore=ExploreConfig(num_trajectories=4, steps_per_trajectory=200),
        episodes=64,
        max_steps=40,
        image_size=32,
    )


MAZE_PRESETS = {"quick": maze_quick, "paper": maze_paper, "fast": maze_fast, "tiny": maze_tiny}


# --- Baselines on the mazes (thesis Table 4.3's methods, in the maze evaluator) ----------------


@dataclasses.dataclass(frozen=True)
class MazeBaselines:
    """The baselines of ``o4a maze --methods ...`` (thesis 4.3.2.3, Table 4.2).

    The learned baselines get the run's O4A backbone and head sizes (same capacity), whatever
    their configs here say. Tuned values are chosen on the validation mazes only (best mean SR,
    then SPL), each validation maze getting its own graph from its own data.

    Attributes:
      gcbc, sptm, ving: the methods' settings.
      gcbc_greedy: the GC-BC sweep: greedy (True) or sampled (False) actions.
      sptm_stop_thresholds: the SPTM sweep of STOP thresholds on R(current, goal).
      ving_stop_thresholds: the ViNG sweep of STOP thresholds on T(current, goal), in steps.
      sweep_episodes: episodes per validation maze and swept value.
    """

    gcbc: GCBCConfig = GCBCConfig()
    sptm: SPTMConfig = SPTMConfig()
    ving: ViNGConfig = ViNGConfig()
    gcbc_greedy: tuple[bool, ...] = (False, True)
    sptm_stop_thresholds: tuple[float, ...] = (0.5, 0.7, 0.9, 0.97)
    ving_stop_thresholds: tuple[float, ...] = (0.5, 1.0, 2.0, 3.0)
    sweep_episodes: int = 100

    def __post_init__(self):
        for name in ("gcbc_greedy", "sptm_stop_thresholds", "ving_stop_thresholds"):
            if not getattr(self, name):
                raise ValueError(f"MazeBaselines.{name} must name at least one value to try")
        if self.sweep_episodes < 1:
            raise ValueError(
                f"MazeBaselines.sweep_episodes must be >= 1, got {self.sweep_episodes}"
            )


def baselines_quick() -> MazeBaselines:
    """CPU-sized baselines beside ``maze_quick``: 3,000 steps each at batch 32.

    Command: ``o4a maze --methods o4a,random,gcbc,sptm,ving,o4a_no_repulsors,o4a_no_attractor``;
    the 3-seed table: ``python -m experiments.maze_baselines --preset quick``
    (``experiments/results/baselines_maze.md`` has the numbers and times).
    """
    o4a = maze_quick().o4a
    fit = FitConfig(3_000, 100, 500, 500)
    return MazeBaselines(
        gcbc=GCBCConfig(o4a.backbone, o4a.heads, batch_size=32, fit=fit),
        sptm=SPTMConfig(o4a.backbone, o4a.heads, batch_size=32, fit=fit),
        ving=ViNGConfig(o4a.backbone, o4a.heads, batch_size=32, fit=fit),
    )


def baselines_paper() -> MazeBaselines:
    """The baselines at the paper preset's scale: O4A's local schedule (100k steps at batch 256).

    The thesis trains its (Habitat) baselines 415k steps; the maze paper preset's local stage is
    100k, and every baseline gets that. Command: ``o4a maze --preset paper --methods ...`` (GPU).
    """
    o4a = maze_paper().o4a
    fit = FitConfig(100_000, 1_000, 5_000, 5_000)
    return MazeBaselines(
        gcbc=GCBCConfig(o4a.backbone, o4a.heads, batch_size=256, fit=fit),
        sptm=SPTMConfig(o4a.backbone, o4a.heads, batch_size=256, fit=fit),
        ving=ViNGConfig(o4a.backbone, o4a.heads, batch_size=256, fit=fit),
        sweep_episodes=500,
    )


def baselines_fast() -> MazeBaselines:
    """The baselines beside ``maze_fast``: its networks and its local schedule (4k steps at batch
    256, one scan). Command: ``o4a maze --preset fast --methods ...`` (GPU)."""
    o4a = maze_fast().o4a
    fit = FitConfig(4_000, 4_000, 4_000, 4_000)
    return MazeBaselines(
        gcbc=GCBCConfig(o4a.backbone, o4a.heads, batch_size=256, fit=fit),
        sptm=SPTMConfig(o4a.backbone, o4a.heads, batch_size=256, fit=fit),
        ving=ViNGConfig(o4a.backbone, o4a.heads, batch_size=256, fit=fit),
        sweep_episodes=500,
    )


def baselines_tiny() -> MazeBaselines:
    """For tests: a few steps of every baseline."""
    o4a = maze_tiny().o4a
    fit = FitConfig(4, 2, 2, 2)
    return MazeBaselines(
        gcbc=GCBCConfig(o4a.backbone, o4a.heads, batch_size=8, fit=fit),
        sptm=SPTMConfig(o4a.backbone, o4a.heads, batch_size=8, fit=fit),
        ving=ViNGConfig(o4a.backbone, o4a.heads, batch_size=8, fit=fit),
        sptm_stop_thresholds=(0.5, 0.9),
        ving_stop_thresholds=(1.0,),
        sweep_episodes=4,
    )


BASELINE_PRESETS = {
    "quick": baselines_quick,
    "paper": baselines_paper,
    "fast": baselines_fast,
    "tiny": baselines_tiny,
}
