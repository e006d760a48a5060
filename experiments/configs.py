"""Experiment configs: frozen dataclasses, one per table of the thesis, with named presets."""

from __future__ import annotations

import dataclasses
import json

from experiments.duckieformer_world import DriveSpec, PoseSampling
from o4a_jax.augment import AugmentConfig
from o4a_jax.baselines import GCBCConfig, SPTMConfig, ViNGConfig
from o4a_jax.dino import DinoConfig
from o4a_jax.duckieformer.segmentation import SegmenterConfig, SegTrainConfig
from o4a_jax.navigate import NavigationConfig
from o4a_jax.nets import BackboneConfig, HeadsConfig, ResNetConfig
from o4a_jax.nets.patch_cnn import PatchCNNConfig
from o4a_jax.nets.vit import ViTConfig
from o4a_jax.pipeline import O4AConfig
from o4a_jax.train import FitConfig, GeodesicConfig, LocalConfig, OptimConfig, ReachConfig
from sims.indoor import DIFFICULTY_BINS, IndoorConfig, SceneConfig
from sims.indoor import ExploreConfig as IndoorExploreConfig
from sims.maze.explore import ExploreConfig
from sims.render import RenderConfig


def override(config, assignment: str):
    """``config`` with one nested field replaced: ``"o4a.local.margin_neg=2.0"``.

    The value is read as JSON (``null``, numbers, ``true``, lists, quoted strings), else taken
    as a plain string (``o4a.closure_max_distance=margin``); a list replaces a tuple field as a
    tuple. Each level is rebuilt with ``dataclasses.replace``, so the configs' own checks run.

    Raises:
      ValueError: malformed assignment, or a name that is not a field (the known ones listed).
    """
    path, sep, text = assignment.partition("=")
    if not sep or not path:
        raise ValueError(f"override {assignment!r}: expected FIELD.PATH=VALUE")
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = text

    def apply(obj, names, where):
        if not dataclasses.is_dataclass(obj):
            raise ValueError(f"override {assignment!r}: {where or 'the config'} is not a config")
        fields = [f.name for f in dataclasses.fields(obj)]
        if names[0] not in fields:
            raise ValueError(
                f"override {assignment!r}: {type(obj).__name__} has no field {names[0]!r} "
                f"(fields: {', '.join(fields)})"
            )
        current = getattr(obj, names[0])
        if len(names) > 1:
            new = apply(current, names[1:], f"{where}.{names[0]}".lstrip("."))
        else:
            new = tuple(value) if isinstance(current, tuple) and isinstance(value, list) else value
        return dataclasses.replace(obj, **{names[0]: new})

    return apply(config, path.split("."), "")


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
    Thesis Table 4.1: SR 0.94, SPL 0.78 averaged over omaze, room, random_shape4. Measured on one
    H100 (``experiments/results/maze.md``, 3 seeds): SR 0.999 +- 0.001, SPL 0.996 +- 0.003,
    435-443 s a seed including compilation.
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
    Loop closures only within the siamese positive margin, as in the quick preset: without it
    the same command on an H200 (``maze_fast_h200_no_margin.md``) put 14 wormholes into seed 0's
    room (closure precision 0.52, SR 0.702), where the H100 run had none.

    Command: ``o4a maze --preset fast --seeds 0 1 2`` (one GPU).
    Measured before the margin, on one H100 (``experiments/results/maze_fast.md``): SR 0.998
    +- 0.003, SPL 0.979 +- 0.008 over 3 seeds (every seed's mean SR >= 0.994; seed 0's room
    0.984); 189 s for 3 seeds in one process, compilation included (seed 0 104 s, later seeds
    40-45 s). With the margin: not measured on a GPU yet.
    """
    paper = maze_paper()
    o4a = dataclasses.replace(
        paper.o4a,
        local_fit=FitConfig(4_000, 4_000, 4_000, 4_000),
        dynamics_fit=FitConfig(4_000, 4_000, 4_000, 4_000),
        geodesic_fit=FitConfig(3_000, 3_000, 0, 3_000),
        closure_max_distance="margin",
    )
    return dataclasses.replace(paper, o4a=o4a)


def maze_quick() -> MazeExperiment:
    """A CPU-sized run of the same pipeline: smaller networks, data and schedules.

    Command: ``o4a maze --out runs/maze_quick`` (the README's default, 2 CPU cores; 3 seeds by
    default). Two departures from the thesis keep its short schedule robust on unseen mazes
    (measured in ``experiments/results/maze_quick.md``): loop closures only within the siamese
    positive margin (``closure_max_distance="margin"``: f-dagger's rare false closures between
    distant cells, which bent p+, all had d_h > m+), and f also fitted on each test maze's own
    exploration transitions (``dynamics_on_navigated``); and h, f-dagger continue the best of 3
    initialisations after 500 steps, by val-maze loss (``local_restarts``). 40 px images put
    exactly 2 pixels on each of the 20 x 20 cells (64 px blurs the grid unevenly) and cost 2.5x
    less to convolve.
    """
    return MazeExperiment(
        o4a=O4AConfig(
            # XLA's own convolutions: at 40 px and these widths the im2col weight gradient
            # ("auto" on CPU) measured 0.57x their speed (conv_bench_cpu.md)
            backbone=BackboneConfig(
                channels=(8, 8, 16, 16, 32, 32), hidden=(128, 128), code_dim=32, conv_impl="xla"
            ),
            heads=HeadsConfig((128,) * 3, (128,) * 3, (128,) * 5),
            local=LocalConfig(batch_size=32, negatives_temporal=1),
            local_fit=FitConfig(4_500, 100, 500, 500),
            dynamics_fit=FitConfig(6_000, 500, 1_000, 1_000),
            geodesic_fit=FitConfig(8_000, 1_000, 0, 2_000),
            dynamics_batch_size=256,
            dynamics_edges="chain",
            dynamics_on_navigated=True,
            closure_max_distance="margin",
            local_restarts=3,
            local_restart_steps=500,
            navigation=NavigationConfig(buffer_size=20, repulsor_radius=1.0, stop_threshold=0.5),
        ),
        explore=ExploreConfig(num_trajectories=4, steps_per_trajectory=500),
        episodes=500,
        max_steps=250,
        image_size=40,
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


# --- Baselines (thesis Table 4.3's methods, in the maze and indoor evaluators) ----------------


@dataclasses.dataclass(frozen=True)
class BaselinesConfig:
    """The baselines of ``o4a maze --methods ...`` and ``o4a indoor-nav --methods ...`` (thesis
    4.3.2.3, Table 4.2).

    The learned baselines get the run's O4A backbone and head sizes (same capacity), whatever
    their configs here say. Tuned values are chosen on validation episodes only (best mean SR,
    then SPL): on the mazes those of the validation mazes, each getting its own graph from its
    own data; indoors episodes drawn apart from the test episodes in the same scenes.

    Attributes:
      gcbc, sptm, ving: the methods' settings.
      gcbc_greedy: the GC-BC sweep: greedy (True) or sampled (False) actions.
      sptm_stop_thresholds: the SPTM sweep of STOP thresholds on R(current, goal).
      ving_stop_thresholds: the ViNG sweep of STOP thresholds on T(current, goal), in steps.
      sweep_episodes: episodes per validation maze (indoors: per scene and difficulty bin) and
        swept value.
      waypoint_offset: SPTM's and ViNG's controller, the locomotion network L that steers to
        their waypoints: ``gcbc``'s network and schedule trained with hindsight goals 1 to this
        many steps ahead (10: SPTM's positive window l and ViNG's edge threshold, the waypoint
        distances their graphs plan over), one policy per seed shared by both. None steers with
        O4A's f-dagger instead, which was trained on one-step pairs only.
    """

    gcbc: GCBCConfig = GCBCConfig()
    sptm: SPTMConfig = SPTMConfig()
    ving: ViNGConfig = ViNGConfig()
    gcbc_greedy: tuple[bool, ...] = (False, True)
    # Wide on purpose: on the quick mazes (seed 0, 05a1511 checkpoints) ViNG's T read 4.9-7.3
    # steps with the agent on the goal cell (identical images recur at many offsets in the
    # exploration data); SPTM's R(current, goal) was >= 0.5 at every start and never reached
    # 0.7 in 250 steps. The earlier grids (T <= 3; R 0.5 or >= 0.7) made both stop at once or
    # never (SR 0 on every validation maze). The samplers now label pairs by the images
    # (``baselines.common.observed_offsets``), which fixed T(o, o) and SPTM's negatives. With
    # the waypoint policy and the oracle's STOP, SPTM then reached omaze's goal cell in 62% of
    # 100 episodes (seed 0), but its own STOP at R >= 0.9 fired about 2 cells short (SR 0.16;
    # R >= 0.95: 0.38; 0.97: 0.10; ``baselines_maze_diag.md``): the grid's top end decides.
    sptm_stop_thresholds: tuple[float, ...] = (0.8, 0.9, 0.92, 0.94, 0.95, 0.96, 0.97)
    ving_stop_thresholds: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0)
    sweep_episodes: int = 100
    waypoint_offset: int | None = 10

    def __post_init__(self):
        if self.waypoint_offset is not None and self.waypoint_offset < 1:
            raise ValueError(
                f"BaselinesConfig.waypoint_offset must be None or >= 1, got {self.waypoint_offset}"
            )
        for name in ("gcbc_greedy", "sptm_stop_thresholds", "ving_stop_thresholds"):
            if not getattr(self, name):
                raise ValueError(f"BaselinesConfig.{name} must name at least one value to try")
        if self.sweep_episodes < 1:
            raise ValueError(
                f"BaselinesConfig.sweep_episodes must be >= 1, got {self.sweep_episodes}"
            )


def baselines_quick() -> BaselinesConfig:
    """CPU-sized baselines beside ``maze_quick``: 3,000 steps each at batch 32.

    Command: ``o4a maze --methods o4a,random,gcbc,sptm,ving,o4a_no_repulsors,o4a_no_attractor``;
    the 3-seed table: ``python -m experiments.maze_baselines --preset quick``
    (``experiments/results/baselines_maze.md`` has the numbers and times).
    """
    o4a = maze_quick().o4a
    fit = FitConfig(3_000, 100, 500, 500)
    return BaselinesConfig(
        gcbc=GCBCConfig(o4a.backbone, o4a.heads, batch_size=32, fit=fit),
        sptm=SPTMConfig(o4a.backbone, o4a.heads, batch_size=32, fit=fit),
        ving=ViNGConfig(o4a.backbone, o4a.heads, batch_size=32, fit=fit),
    )


def baselines_paper() -> BaselinesConfig:
    """The baselines at the paper preset's scale: O4A's local schedule (100k steps at batch 256).

    The thesis trains its (Habitat) baselines 415k steps; the maze paper preset's local stage is
    100k, and every baseline gets that. Command: ``o4a maze --preset paper --methods ...`` (GPU).
    """
    o4a = maze_paper().o4a
    fit = FitConfig(100_000, 1_000, 5_000, 5_000)
    return BaselinesConfig(
        gcbc=GCBCConfig(o4a.backbone, o4a.heads, batch_size=256, fit=fit),
        sptm=SPTMConfig(o4a.backbone, o4a.heads, batch_size=256, fit=fit),
        ving=ViNGConfig(o4a.backbone, o4a.heads, batch_size=256, fit=fit),
        sweep_episodes=500,
    )


def baselines_fast() -> BaselinesConfig:
    """The baselines beside ``maze_fast``: its networks, batch and local schedule (one scan),
    whatever that preset's local stage is. Command: ``o4a maze --preset fast --methods ...``
    (GPU)."""
    o4a = maze_fast().o4a
    fit, batch = o4a.local_fit, o4a.local.batch_size
    return BaselinesConfig(
        gcbc=GCBCConfig(o4a.backbone, o4a.heads, batch_size=batch, fit=fit),
        sptm=SPTMConfig(o4a.backbone, o4a.heads, batch_size=batch, fit=fit),
        ving=ViNGConfig(o4a.backbone, o4a.heads, batch_size=batch, fit=fit),
        sweep_episodes=500,
    )


def baselines_tiny() -> BaselinesConfig:
    """For tests: a few steps of every baseline."""
    o4a = maze_tiny().o4a
    fit = FitConfig(4, 2, 2, 2)
    return BaselinesConfig(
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


# ---------------------------------------------------------------------------------------------
# Duckie-Former (thesis chapter 3): Tables 3.1-3.3, Fig. 3.4.


@dataclasses.dataclass(frozen=True)
class DuckieFormerModel:
    """One segmenter of the tables.

    Attributes:
      segmenter: backbone + head (the ViT's truncation sets the row's ``vit{b}`` name).
      pretraining: "dino" (the backbone from ``o4a duckieformer pretrain``) or "none".
      finetune: after the head, fine-tune everything (thesis: the Table 3.1 models are).
      seeds: training seeds of this model (None: the experiment's).
    """

    segmenter: SegmenterConfig
    pretraining: str = "dino"
    finetune: bool = True
    seeds: tuple[int, ...] | None = None

    def __post_init__(self):
        if self.pretraining not in ("dino", "none"):
            raise ValueError(f"pretraining must be 'dino' or 'none', got {self.pretraining!r}")
        if self.pretraining == "dino" and self.segmenter.backbone != "vit":
            raise ValueError(
                "DINO pretraining is for the ViT backbone (the CNNs train from scratch)"
            )

    @property
    def tag(self) -> str:
        return f"{self.segmenter.name}_{self.pretraining}"


@dataclasses.dataclass(frozen=True)
class DuckieFormerExperiment:
    """Chapter 3 end to end: DINO pretraining on rendered frames, patch segmentation, driving.

    Attributes:
      maps: Duckietown maps the frames come from (random poses on their roads).
      train_hw: (height, width) of the training frames.
      labelled: labelled frames (train, val, test) (thesis: 70 / 15 / 15).
      unlabelled: frames for DINO.
      poses: the pose distribution of the frames.
      dino: DINO's settings (its ``vit`` is every ViT row's backbone, truncated per row).
      dino_fit: DINO's training rhythm (``num_steps`` must equal ``dino.num_steps``).
      pretrain_budget_s: stop DINO after this many seconds (keeping the last checkpoint);
        None: run all steps.
      models: the segmenters to train and evaluate.
      augment: the training augmentations (None: none).
      head: the head-only phase (Adam 1e-3).
      head_fit: its rhythm (eval_every: validation for the best balanced accuracy).
      finetune: the fine-tuning phase (AdamW 1e-4).
      finetune_fit: its rhythm.
      seeds: training seeds (each model is trained once per seed).
      curve_sizes: training-set sizes of the mIoU curve (the first model, first seed); ().
      depth_sweep: ViT depths b of Fig. 3.4 (head only, with and without augmentations,
        DINO and random init, every seed); ().
      sweep_finetune: depths of Fig. 3.4's fine-tuned series (augmentations, DINO); ().
      eval_hws: (height, width) the test split is rendered and scored at.
      bench_hws: (height, width) of the throughput benchmark.
      bench_batch: images per call in the speed columns of ``eval``.
      bench_batches: images per call at each of ``bench_hws`` in ``bench`` (() : bench_batch).
      bench_dtype: compute dtype of the benchmark on GPU ("bfloat16" with cuDNN attention).
      drives: closed-loop runs (map, task, laps).
      drive_models: (model tag, (height, width)) pairs to drive.
      drive_baselines: controllers driven beside them at the same resolutions ("oracle": the
        exact patch labels; "hsv": the classic Duckietown stack, lane following only).
      seed: seed of the data and of pretraining.
    """

    maps: tuple[str, ...] = ("loop_empty", "small_loop", "loop_obstacles")
    train_hw: tuple[int, int] = (480, 640)
    labelled: tuple[int, int, int] = (70, 15, 15)
    unlabelled: int = 4096
    poses: PoseSampling = PoseSampling()
    dino: DinoConfig = DinoConfig()
    dino_fit: FitConfig = FitConfig(10_000, 500, 0, 500)
    pretrain_budget_s: float | None = None
    models: tuple[DuckieFormerModel, ...] = ()
    augment: AugmentConfig | None = AugmentConfig()
    head: SegTrainConfig = SegTrainConfig.head_only()
    head_fit: FitConfig = FitConfig(14_000, 700, 700, 0)
    finetune: SegTrainConfig = SegTrainConfig.fine_tuning()
    finetune_fit: FitConfig = FitConfig(14_000, 700, 700, 0)
    seeds: tuple[int, ...] = (0, 1, 2)
    curve_sizes: tuple[int, ...] = ()
    depth_sweep: tuple[int, ...] = ()
    sweep_finetune: tuple[int, ...] = ()
    eval_hws: tuple[tuple[int, int], ...] = ((240, 320), (480, 640), (960, 1280))
    bench_hws: tuple[tuple[int, int], ...] = ((240, 240), (480, 480), (960, 960))
    bench_batch: int = 1
    bench_batches: tuple[int, ...] = ()
    bench_dtype: str = "float32"
    drives: tuple[DriveSpec, ...] = ()
    drive_models: tuple[tuple[str, tuple[int, int]], ...] = ()
    drive_baselines: tuple[str, ...] = ("oracle", "hsv")
    seed: int = 0

    def __post_init__(self):
        if self.dino_fit.num_steps != self.dino.num_steps:
            raise ValueError("dino_fit.num_steps must equal dino.num_steps (the schedules)")
        if self.bench_batches and len(self.bench_batches) != len(self.bench_hws):
            raise ValueError("bench_batches needs one batch size per bench_hws entry")
        if min(self.labelled) < 1:
            raise ValueError(f"labelled (train, val, test) must all be >= 1, got {self.labelled}")
        tags = [m.tag for m in self.models]
        if len(set(tags)) != len(tags):
            raise ValueError(f"two models share a tag: {tags}")
        if set(self.drive_baselines) - {"oracle", "hsv"}:
            raise ValueError(
                f"drive_baselines must be 'oracle' / 'hsv', got {self.drive_baselines}"
            )
        for tag, _ in self.drive_models:
            if tag not in tags:
                raise ValueError(f"drive model {tag!r} is not among the models {tags}")

    def model(self, tag: str) -> DuckieFormerModel:
        for m in self.models:
            if m.tag == tag:
                return m
        raise ValueError(f"no model {tag!r} (models: {[m.tag for m in self.models]})")


def _df_vit(vit: ViTConfig, blocks: int) -> SegmenterConfig:
    return SegmenterConfig(vit=dataclasses.replace(vit, blocks=blocks))


def duckieformer_quick() -> DuckieFormerExperiment:
    """The whole chapter on a 2-core CPU: a 3-block ViT (width 96) pretrained with DINO (300
    steps of 16 frames) on 600 rendered 96x128 frames; the 1- and 3-block heads trained and
    fine-tuned on 70 labelled frames (3 seeds), beside the 3-block ViT from random init (3
    seeds) and both CNN baselines (width 16, 1 seed); the mIoU curve over 10-200 labelled
    frames; scores at 48x64 / 96x128 / 192x256 (the 240p / 480p / 960p ladder at a fifth);
    the 1-block ViT, the oracle mask and the HSV stack driving small_loop (1 outer + 1 inner
    loop). Every frame (pretraining, labelled sets, the drive's camera) in the realistic looks
    (textures, lighting, distractors, the Duckiebot lens), as in the paper preset.

    Command: ``o4a duckieformer all --preset quick --out runs/df_quick`` (or the stages
    ``pretrain``, ``train``, ``eval``, ``drive`` in turn).
    Runtime and expected metrics: README (measured on a shared 2-core CPU).
    """
    vit = ViTConfig(width=96, depth=3, num_heads=3, pos_grid=(8, 8), query_chunk=256)
    dino = DinoConfig(
        vit=vit,
        out_dim=256,
        hidden_dim=256,
        bottleneck_dim=64,
        global_size=64,
        local_size=32,
        num_local=2,
        global_scale=(0.4, 1.0),
        local_scale=(0.1, 0.4),
        batch_size=16,
        num_steps=300,
        learning_rate=8e-3,  # peak 5e-4 at batch 16
        warmup_steps=30,
        weight_decay=0.04,
        weight_decay_end=0.1,
        warmup_teacher_temp=0.02,
        teacher_temp=0.02,
        momentum_teacher=0.996,
        freeze_last_layer_steps=15,
    )
    cnn = PatchCNNConfig(width=16, groups=8)
    models = (
        DuckieFormerModel(_df_vit(vit, 1), "dino"),
        DuckieFormerModel(_df_vit(vit, 3), "dino"),
        DuckieFormerModel(_df_vit(vit, 3), "none"),
        DuckieFormerModel(SegmenterConfig(backbone="cnn", cnn=cnn), "none", seeds=(0,)),
        DuckieFormerModel(
            SegmenterConfig(backbone="cnn", cnn=dataclasses.replace(cnn, name="cnn32t")),
            "none",
            seeds=(0,),
        ),
    )
    return DuckieFormerExperiment(
        train_hw=(96, 128),
        unlabelled=600,
        poses=PoseSampling(realistic=True),
        dino=dino,
        dino_fit=FitConfig(300, 50, 0, 100),
        models=models,
        head=SegTrainConfig.head_only(batch_size=8),
        head_fit=FitConfig(300, 100, 100, 0),
        finetune=SegTrainConfig.fine_tuning(batch_size=8),
        finetune_fit=FitConfig(200, 100, 100, 0),
        seeds=(0, 1, 2),
        curve_sizes=(10, 30, 70, 200),
        eval_hws=((48, 64), (96, 128), (192, 256)),
        bench_hws=((48, 64), (96, 128), (192, 256)),
        bench_batch=8,
        drives=(DriveSpec("small_loop", "lane_following", 1, 1, 1),),
        drive_models=(("vit1_dino", (96, 128)),),
    )


def duckieformer_tiny() -> DuckieFormerExperiment:
    """For tests: every stage in seconds (24x32 frames, a 1-block width-32 ViT)."""
    vit = ViTConfig.named("vit_nano8", depth=1, pos_grid=(2, 2), query_chunk=1024)
    dino = DinoConfig(
        vit=vit,
        out_dim=32,
        hidden_dim=32,
        bottleneck_dim=16,
        global_size=16,
        local_size=8,
        num_local=1,
        batch_size=4,
        num_steps=4,
        warmup_steps=1,
    )
    return DuckieFormerExperiment(
        maps=("small_loop",),
        train_hw=(24, 32),
        labelled=(6, 3, 3),
        unlabelled=16,
        poses=PoseSampling(batch=8),
        dino=dino,
        dino_fit=FitConfig(4, 2, 0, 0),
        models=(DuckieFormerModel(_df_vit(vit, 1), "dino"),),
        head=SegTrainConfig.head_only(batch_size=2),
        head_fit=FitConfig(4, 2, 2, 0),
        finetune=SegTrainConfig.fine_tuning(batch_size=2),
        finetune_fit=FitConfig(2, 2, 2, 0),
        seeds=(0,),
        curve_sizes=(3, 6),
        depth_sweep=(1,),
        sweep_finetune=(1,),
        eval_hws=((24, 32),),
        bench_hws=((24, 32),),
        bench_batch=2,
        drives=(DriveSpec("small_loop", "lane_following", 1, 0, 1, max_steps=6),),
        drive_models=(("vit1_dino", (24, 32)),),
        drive_baselines=(),
    )


def duckieformer_paper() -> DuckieFormerExperiment:
    """The thesis's chapter at its scale, for one H100: ViT-S/8 pretrained with DINO on 4,096
    rendered 480p frames in the realistic looks (Duckiebot lens, textures, distractors; the
    labelled frames and the closed loop see them too) (bfloat16, fused attention; stopped at 6
    minutes), heads and
    fine-tuning at 480p (batch 8 x 1,750 steps = the thesis's 200 epochs of 70 frames, each
    phase), Table 3.1 rows at 240p / 480p / 960p (4:3) and speed at 240 / 480 / 960 px square,
    Fig. 3.4's sweep b = 1..12, the labelled-frames curve 10..1,000, Tables 3.2 / 3.3 laps.

    Commands: one stage (or ``--only`` a few models) per GPU call, each under 9 minutes;
    README lists them. Expected (thesis): the 3-block ViT at 480p mIoU 0.86 / mAcc 0.90; the
    1-block ViT at 240p batched >= 20,000 images/s on one H100.
    """
    vit = ViTConfig(dtype="bfloat16", attention="fused")
    dino = DinoConfig(
        vit=vit,
        batch_size=64,
        num_steps=1500,
        warmup_steps=150,
        warmup_teacher_temp=0.04,
        teacher_temp=0.07,
        warmup_teacher_temp_steps=300,
        freeze_last_layer_steps=150,
    )
    seg_vit = dataclasses.replace(vit, dtype="float32", attention="chunked")
    models = (
        DuckieFormerModel(_df_vit(seg_vit, 1), "dino"),
        DuckieFormerModel(_df_vit(seg_vit, 3), "dino"),
        DuckieFormerModel(_df_vit(seg_vit, 3), "none"),
        DuckieFormerModel(SegmenterConfig(backbone="cnn", cnn=PatchCNNConfig("cnn24")), "none"),
        DuckieFormerModel(SegmenterConfig(backbone="cnn", cnn=PatchCNNConfig("cnn32t")), "none"),
    )
    lane = dict(outer_loops=2, inner_loops=3, robots=1)
    return DuckieFormerExperiment(
        train_hw=(480, 640),
        unlabelled=4096,
        poses=PoseSampling(realistic=True),
        dino=dino,
        dino_fit=FitConfig(1500, 50, 0, 250),
        pretrain_budget_s=360.0,
        models=models,
        head=SegTrainConfig.head_only(batch_size=8),
        head_fit=FitConfig(1750, 175, 175, 0),
        finetune=SegTrainConfig.fine_tuning(batch_size=8),
        finetune_fit=FitConfig(1750, 175, 175, 0),
        seeds=(0, 1, 2),
        curve_sizes=(10, 30, 70, 100, 300, 1000),
        depth_sweep=tuple(range(1, 13)),
        sweep_finetune=(1, 2, 3, 4),
        eval_hws=((240, 320), (480, 640), (960, 1280)),
        bench_hws=((240, 240), (480, 480), (960, 960)),
        bench_batch=64,
        bench_batches=(1024, 256, 32),
        bench_dtype="bfloat16",
        drives=(
            DriveSpec("loop_empty", "lane_following", **lane),
            DriveSpec("small_loop", "lane_following", **lane),
            DriveSpec("loop_obstacles", "obstacle_avoidance", **lane),
        ),
        drive_models=(
            ("vit1_dino", (240, 320)),
            ("vit1_dino", (480, 640)),
            ("vit3_dino", (240, 320)),
            ("vit3_dino", (480, 640)),
        ),
    )


DUCKIEFORMER_PRESETS = {
    "quick": duckieformer_quick,
    "paper": duckieformer_paper,
    "tiny": duckieformer_tiny,
}


# ---------------------------------------------------------------------------------------------
# O4A indoors (thesis 4.3.2, Tables 4.2 and 4.3) on the MJX indoor world.

# Eight procedural scenes spanning the thesis's 67-121 m^2 of free floor (its Gibson scenes:
# 67, 75, 90, 90, 107, 114, 114, 121 m^2); the free areas are those of ``sims.indoor.procgen``.
INDOOR_SCENES = (
    "office_3",  # 71.0 m^2
    "apartment_3",  # 73.6
    "office_2",  # 80.0
    "apartment_2",  # 83.3
    "office_1",  # 93.3
    "apartment_1",  # 95.6
    "office_5",  # 108.3
    "apartment_4",  # 118.8
)
# Two real buildings (crops of the Willow Garage map, sims/indoor/plans/CREDITS.md), shipped with
# the package so a fresh clone has them; the paper preset trains and navigates in them too.
INDOOR_REAL_SCENES = (
    "willow_offices",  # 82.2 m^2
    "willow_core",  # 93.1
)
TABLE_4_3_METHODS = (  # the thesis's rows, the default of IndoorNavExperiment.methods
    "o4a",
    "o4a_no_repulsors",
    "o4a_no_attractor",
    "random",
    "gcbc",
    "sptm",
    "ving",
)
# every row ``--methods`` takes; appended after the thesis's, since a learned baseline's
# training key folds in its index here. o4a_warp: O4A with ``view_warp`` in f's place (not the
# thesis's: a forward model from camera geometry; IndoorNavExperiment.warp_depth)
INDOOR_METHODS = (*TABLE_4_3_METHODS, "o4a_warp")

# Fig. 4.6's augmentations for navigation images: small crops and shifts, colour jitter, blur;
# no mirror (it would swap the rotations) and no rotation (the cameras stay level).
INDOOR_AUGMENT = AugmentConfig(
    crop_scale=(0.8, 1.0),
    flip=0.0,
    max_shift=0.05,
    scale=(1.0, 1.0),
    max_rotation_deg=0.0,
    brightness=0.3,
    contrast=0.3,
    saturation=0.3,
    hue=0.02,
    jitter_p=0.8,
    blur_sigma=(0.1, 1.0),
    blur_p=0.3,
)


@dataclasses.dataclass(frozen=True)
class IndoorNavExperiment:
    """Table 4.3: O4A and its baselines on indoor scenes, per difficulty bin.

    Every scene of ``scenes`` trains h, f-dagger and f on its train split (as the thesis's
    eight Gibson scenes do) and gets its own graph and p+; scenes given as test scenes (the
    command's ``--test-scenes``) only get a graph and p+ from their own exploration data.
    Navigation runs in every scene over the difficulty bins.

    Attributes:
      scenes: procedural scene names or map_server YAML paths (``PATH.yaml[@x0,y0,x1,y1]``
        crops to that box, metres).
      world: the indoor world's static settings (cameras, image size, sensors, goal pool).
      scene: how the plans become scenes (wall height, the rooms' paints, wall features).
      explore: exploration data (thesis: 30,000 observations per scene, 70/30 split).
      o4a: the O4A pipeline's settings (ResNet backbone, margins, schedules, navigation).
      methods: rows of the table, among ``INDOOR_METHODS`` (default: the thesis's,
        ``TABLE_4_3_METHODS``).
      bins: difficulty bins (name, min m, max m or None) by geodesic start-goal distance.
      episodes: episodes per bin per scene (thesis: 1,000).
      max_steps: the step cap of an episode (thesis: 500).
      map_resolution: cell size map_server maps are downsampled to, metres.
      seed: the run's seed (data, initialisation, episodes).
      warp_depth: the scene depth, metres, that ``o4a_warp``'s FORWARD zoom assumes
        (``view_warp.ViewWarpConfig.depth``; 2 m chosen on pixel errors,
        ``experiments/results/indoor_quick_warp_check_cpu.md``).
    """

    scenes: tuple[str, ...] = INDOOR_SCENES
    world: IndoorConfig = IndoorConfig()
    scene: SceneConfig = SceneConfig()
    explore: IndoorExploreConfig = IndoorExploreConfig()
    o4a: O4AConfig = O4AConfig()
    methods: tuple[str, ...] = TABLE_4_3_METHODS
    bins: tuple[tuple[str, float, float | None], ...] = tuple(
        (name, lo, hi) for name, (lo, hi) in DIFFICULTY_BINS.items()
    )
    episodes: int = 1000
    max_steps: int = 500
    map_resolution: float = 0.1
    seed: int = 0
    warp_depth: float = 2.0

    def __post_init__(self):
        bad = set(self.methods) - set(INDOOR_METHODS)
        if bad or not self.methods:
            raise ValueError(f"methods must be among {INDOOR_METHODS}, got {self.methods}")
        if not self.warp_depth > 0:
            raise ValueError(
                f"warp_depth is the depth o4a_warp assumes, > 0 m; got {self.warp_depth}"
            )
        if self.episodes < 1 or self.max_steps < 1:
            raise ValueError("episodes and max_steps must be positive")
        if not isinstance(self.o4a.backbone, ResNetConfig):
            raise ValueError("the indoor experiment uses the ResNet backbone (thesis 4.3.2.2)")
        if self.o4a.navigation.goal_reversed and not self.world.reversed_is_half_turn():
            raise ValueError(
                "o4a.navigation.goal_reversed reads the goal image with its cameras in reverse "
                "order, which needs them to face opposite ways in pairs; got cameras "
                f"{self.world.cameras}"
            )


def _indoor_o4a(
    resnet: ResNetConfig,
    heads: HeadsConfig,
    batch: int,
    fits: tuple[FitConfig, FitConfig, FitConfig],
    dynamics_batch: int,
    geodesic_batch: int,
    augment: AugmentConfig | None,
    encode_batch: int,
    in_batch: int = 0,
    forward_weight: float = 0.0,
) -> O4AConfig:
    """Table 4.2's O4A settings (m+ 1, m- 10, |B| 500, m_r 2.5, thresh 3.5) at some scale.

    ``in_batch`` > 0: that many in-batch negatives (``LocalConfig.negatives_in_batch``) in place
    of the drawn same-world and any-world ones (the temporal one stays); ``forward_weight``:
    ``LocalConfig.forward_weight``. Both ours, not the thesis's."""
    drawn = 0 if in_batch else 1
    return O4AConfig(
        backbone=resnet,
        heads=heads,
        local=LocalConfig(
            batch_size=batch,
            negatives_same_world=drawn,
            negatives_any_world=drawn,
            margin_pos=1.0,
            margin_neg=10.0,
            negatives_temporal=1,
            augment=augment,
            forward_weight=forward_weight,
            negatives_in_batch=in_batch,
        ),
        local_fit=fits[0],
        dynamics_fit=fits[1],
        geodesic_fit=fits[2],
        optim=OptimConfig(5e-4),
        dynamics_batch_size=dynamics_batch,
        geodesic=GeodesicConfig(batch_size=geodesic_batch, input_noise=0.1),
        navigation=NavigationConfig(buffer_size=500, repulsor_radius=2.5, stop_threshold=3.5),
        dynamics_edges="all",
        encode_batch=encode_batch,
    )


def indoor_paper() -> IndoorNavExperiment:
    """The thesis's protocol (4.3.2) scaled to one H100, in stages of under 9 minutes each.

    The eight procedural scenes and the two real ones (``INDOOR_REAL_SCENES``), 60 trajectories x
    500 steps each (30,000 observations per scene, 70/30 split), two 96x96 cameras, ResNet-18 +
    1-D fusion in bfloat16, batch 512 with Fig. 4.6's augmentations.

    - h + f-dagger: 9k steps (thesis 410k) with 16 in-batch negatives beside one temporal
      negative and the forward term (``LocalConfig.negatives_in_batch``, ``forward_weight``;
      ours): a step is 3,072 images (anchors, positives, negatives, two cameras), 36.3 ms on
      an H200, and the 9,000 fit one call (465 s, ``indoor_paper_ibf_local_gpu.md``). The
      thesis's three drawn negatives made a step of 5,120 images, 57.8 ms, and 5,000 steps a
      call (``indoor_paper_local_5k_gpu.md``). On the quick preset the two options lifted what
      the potential reaches with the oracle's STOP from 0.07 to 0.22 of the easy goals over 3
      seeds (``indoor_quick_ibf_cpu.md``); on this preset, evaluated on the CPU on 4 of the 10
      scenes (seed 0, ``indoor_paper_ibf_sweep4_cpu.md``), 0.52 / 0.29 / 0.12 / 0.08 with the
      oracle's STOP against Random's 0.52 / 0.21 / 0.04 / 0.00, 0.19 / 0.04 / 0.10 / 0.04 with
      its own.
    - Closures within d_h <= m+ (``closure_max_distance="margin"``; the thesis keeps all): the
      setting both heads calls ran with, 467 s here (``indoor_paper_ibf_heads_gpu.md``).
    - f 100k and p+ 200k steps (thesis 330k each), p+ targets from 256 Dijkstra sources per
      scene; 1,000 episodes per bin per scene, at most 500 steps.

    Commands (one device call each, resuming from ``--out``): ``--stage local``, ``--stage
    heads`` (exports the model), ``--stage eval --methods M`` once per method. The shipped
    objective's run, seed 0 on an H200 with 300 episodes a bin
    (``experiments/results/indoor_paper_seed0_gpu.md``): O4A easy SR 0.03 against Random's
    0.50. A longer local stage: ``--set o4a.local_slices=N`` with N times the steps, one call
    a slice (the forward term's model g travels in the hand-off from slice to slice).
    What travels between the calls: the local stage's hand-off (``seed_S/checkpoints/local/
    handoff-*.safetensors``, ``handoff.json`` and ``inputs.json``: h and f-dagger in bfloat16,
    23.3 MB), which ``--stage heads`` on a fresh machine resumes from without retraining. Its
    orbax checkpoints (optimizer state too, about 135 MB in hundreds of files) cannot come back
    from a device call (8 files, 64 MiB), so a local stage (or slice) must finish within one
    call. The export (``seed_S/model``), which ``--stage eval`` on a fresh machine runs from,
    is in bfloat16 too (f, p+ and r rounded as they are trained): 34.4 MB (ResNet-18 22.5 MB,
    ten 256-wide p+ 1.05 MB each) against 69 MB in float32.
    ``experiments/jobs/indoor_paper_gpu.sh`` runs one stage a call.
    Expected (thesis Table 4.3, O4A row): SR 0.95 / 0.93 / 0.90 / 0.85, SPL 0.65, CFT 0.96.
    """
    resnet = ResNetConfig(code_dim=256, compute_dtype="bfloat16")
    fits = (
        FitConfig(9_000, 500, 0, 1_000),
        FitConfig(100_000, 10_000, 0, 50_000),
        FitConfig(200_000, 10_000, 0, 50_000),
    )
    o4a = _indoor_o4a(
        resnet, HeadsConfig(), 512, fits, 1024, 1024, INDOOR_AUGMENT, 2048,
        in_batch=16, forward_weight=1.0,
    )  # fmt: skip
    scenes = INDOOR_SCENES + INDOOR_REAL_SCENES
    return IndoorNavExperiment(
        scenes=scenes,
        world=IndoorConfig(),
        explore=IndoorExploreConfig(
            num_trajectories=len(scenes) * 60, steps=500, val_fraction=0.3, batch=120
        ),
        # the local stage's hand-off in bfloat16 (23.3 MB, twice that in float32): what the
        # heads call carries beside the wheels within one device call's 64 MiB
        o4a=dataclasses.replace(
            o4a, graph_max_goals=256, handoff_dtype="bfloat16", closure_max_distance="margin"
        ),
        episodes=1000,
        max_steps=500,
    )


def indoor_quick() -> IndoorNavExperiment:
    """A CPU-sized run on the two smallest scenes: 32x32 cameras, a narrow ResNet (one block
    per stage), 3,000 observations per scene, 24 episodes per bin, 250 steps at most.

    h + f-dagger with 16 in-batch negatives and the forward term, as on the paper preset: over
    3 seeds (round 19, exports trained on an AMD EPYC of family 26) the potential then reaches
    0.22 / 0.13 of the easy / medium goals with the oracle's STOP, against 0.07 / 0.02 with the
    thesis's drawn negatives and no term, and Random's 0.37 / 0.17 (``indoor_quick_ibf_cpu.md``);
    O4A's own STOP 0.05 / 0.02. On three exports retrained on a family-23 EPYC (round 21,
    ``indoor_quick_warp_cpu.md``): f's guesses with the oracle's STOP 0.17 / 0.09, ``o4a_warp``
    (``view_warp`` in f's place) 0.44 / 0.21 with the oracle's STOP and 0.11 / 0.06 with its own.

    Command: ``o4a indoor-nav --preset quick --out runs/indoor_quick`` (2 CPU cores).
    Expected: O4A's SR on the easy and medium bins well above Random's (README has the table;
    not reached yet).
    """
    resnet = ResNetConfig(
        stage_widths=(16, 32, 64, 64),
        blocks_per_stage=(1, 1, 1, 1),
        stem_width=16,
        fusion_channels=(16, 16, 8, 8, 8),
        code_dim=32,
    )
    heads = HeadsConfig((128,) * 3, (128,) * 3, (128,) * 5)
    fits = (
        FitConfig(2_000, 100, 0, 500),
        FitConfig(2_000, 500, 0, 1_000),
        FitConfig(4_000, 1_000, 0, 2_000),
    )
    return IndoorNavExperiment(
        scenes=INDOOR_SCENES[:2],
        world=IndoorConfig(image=RenderConfig(32, 32, hfov_deg=90.0, max_dist=60.0)),
        explore=IndoorExploreConfig(num_trajectories=12, steps=500, val_fraction=0.3, batch=12),
        # f on the recorded transitions only: a short local stage leaves f-dagger's loop
        # closures too imprecise to label f's edges (as in the maze's quick preset)
        o4a=dataclasses.replace(
            _indoor_o4a(
                resnet,
                heads,
                32,
                fits,
                256,
                256,
                INDOOR_AUGMENT,
                512,
                in_batch=16,
                forward_weight=1.0,
            ),
            dynamics_edges="chain",
        ),
        methods=("o4a", "random"),
        episodes=24,
        max_steps=250,
    )


def indoor_tiny() -> IndoorNavExperiment:
    """For tests: two scenes, 12x12 cameras, a few steps of everything (the reach head too)."""
    resnet = ResNetConfig(
        stage_widths=(4, 8),
        blocks_per_stage=(1, 1),
        stem_width=4,
        fusion_channels=(4, 4),
        code_dim=8,
    )
    heads = HeadsConfig((16,), (16,), (16, 16))
    fits = (FitConfig(2, 2, 0, 2), FitConfig(2, 2, 0, 2), FitConfig(2, 2, 0, 2))
    return IndoorNavExperiment(
        scenes=INDOOR_SCENES[:2],
        world=IndoorConfig(
            image=RenderConfig(12, 12, hfov_deg=90.0, max_dist=30.0), num_range_rays=8, goal_pool=8
        ),
        explore=IndoorExploreConfig(num_trajectories=4, steps=12, val_fraction=0.25, batch=4),
        o4a=dataclasses.replace(
            _indoor_o4a(resnet, heads, 4, fits, 8, 8, INDOOR_AUGMENT, 64),
            reach=ReachConfig(num_steps=2, batch_size=4, chunk_size=2),
        ),
        methods=("o4a", "random"),
        episodes=2,
        max_steps=4,
    )


INDOOR_PRESETS = {"tiny": indoor_tiny, "quick": indoor_quick, "paper": indoor_paper}


# --- Baselines indoors (``o4a indoor-nav --methods gcbc sptm ving``) --------------------------


def _indoor_baselines(
    o4a: O4AConfig, batch: int, fit: FitConfig, **sweeps: tuple | int
) -> BaselinesConfig:
    """GC-BC, SPTM and ViNG (Table 4.2's settings) with an indoor preset's O4A sizes, batch and
    schedule; ``sweeps`` overrides BaselinesConfig's sweeps."""
    sizes = {"backbone": o4a.backbone, "heads": o4a.heads, "batch_size": batch, "fit": fit}
    return BaselinesConfig(
        gcbc=GCBCConfig(**sizes), sptm=SPTMConfig(**sizes), ving=ViNGConfig(**sizes), **sweeps
    )


def indoor_baselines_paper() -> BaselinesConfig:
    """The baselines beside ``indoor_paper``: its networks, batch (512) and local schedule (10k
    steps) for each; 200 validation episodes per scene, bin and swept value.

    Command: ``o4a indoor-nav --preset paper --stage eval --methods gcbc`` (likewise sptm,
    ving), one device call each after ``--stage heads``, resuming if cut short. Not run yet:
    SPTM's graph holds each of a scene's 30,000 images, so its next-hop table alone is 1.8 GB
    a scene (int16) and takes 30,000 host Dijkstras to fill.
    """
    o4a = indoor_paper().o4a
    return _indoor_baselines(o4a, o4a.local.batch_size, o4a.local_fit, sweep_episodes=200)


def indoor_baselines_quick() -> BaselinesConfig:
    """CPU-sized baselines beside ``indoor_quick``: its networks and batch (32), 1,000 steps
    each (half its local stage), two values per sweep on 4 validation episodes per scene and bin.

    Command: ``o4a indoor-nav --preset quick --methods gcbc sptm ving`` (2 CPU cores). Not run
    yet. Measured on synthetic data of the preset's shapes on 2 cores under a load average of
    6: a training step takes 0.12 s (GC-BC, ViNG) to 0.36 s (SPTM), 2-6 minutes for the
    1,000. SPTM is also the slowest to evaluate: it scores every one of a scene's 3,000
    exploration images at every step, 0.4 s a step of 24 episodes there (0.07 s with 300
    images), about 13 minutes for the test episodes under that load.
    """
    return _indoor_baselines(
        indoor_quick().o4a,
        32,
        FitConfig(1_000, 100, 0, 500),
        sptm_stop_thresholds=(0.7, 0.9),
        ving_stop_thresholds=(1.0, 3.0),
        sweep_episodes=4,
    )


def indoor_baselines_tiny() -> BaselinesConfig:
    """For tests: two steps of every baseline, two values per threshold sweep (GC-BC sampled
    only: each greedy value is one more compile of the rollout); as many validation episodes
    per scene and bin as test episodes (2), so one compile serves both."""
    tiny = indoor_tiny()
    return _indoor_baselines(
        tiny.o4a,
        4,
        FitConfig(2, 2, 0, 2),
        gcbc_greedy=(False,),
        sptm_stop_thresholds=(0.5, 0.9),
        ving_stop_thresholds=(1.0, 3.0),
        sweep_episodes=tiny.episodes,
    )


INDOOR_BASELINE_PRESETS = {
    "tiny": indoor_baselines_tiny,
    "quick": indoor_baselines_quick,
    "paper": indoor_baselines_paper,
}
