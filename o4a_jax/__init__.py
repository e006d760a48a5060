"""o4a-jax: One-4-All visual navigation as pure JAX functions.

The public API, by stage of the data flow (exploration data -> backbone -> graph -> heads ->
potential -> rollouts -> metrics):

- data: :class:`Dataset`, :func:`save_dataset`, :func:`load_dataset`, the O4A folder format;
- networks: :func:`make_backbone` (h), :func:`make_locomotion_head` (f-dagger),
  :func:`make_forward_dynamics` (f), :func:`make_geodesic_regressor` (p+);
- losses: :func:`siamese_loss`, :func:`local_distance`;
- graph: :func:`build_graph`, :func:`shortest_paths`;
- training: :func:`fit` and the stage steps in :mod:`o4a_jax.train`; the whole chain in
  :func:`run_pipeline`;
- navigation: :func:`o4a_jax.potential.potential`, :class:`O4AAgent`, :func:`evaluate`;
- metrics: :func:`summarize`.
"""

from o4a_jax import data, graph, losses, metrics, navigate, pipeline, potential, train
from o4a_jax.data import Dataset, export_o4a, import_o4a
from o4a_jax.data import load as load_dataset
from o4a_jax.data import save as save_dataset
from o4a_jax.graph import Graph, build_graph, shortest_paths
from o4a_jax.losses import local_distance, siamese_loss
from o4a_jax.metrics import EpisodeRecord, summarize
from o4a_jax.navigate import NavigationConfig, O4AAgent, O4AParams, evaluate, make_evaluate
from o4a_jax.nets import (
    BackboneConfig,
    HeadsConfig,
    Network,
    make_backbone,
    make_forward_dynamics,
    make_geodesic_regressor,
    make_locomotion_head,
)
from o4a_jax.pipeline import O4AConfig, O4AModel
from o4a_jax.pipeline import run as run_pipeline
from o4a_jax.potential import VisitedBuffer, repulsor
from o4a_jax.train import FitConfig, LocalConfig, NonFiniteLossError, fit

__all__ = [
    "BackboneConfig",
    "Dataset",
    "EpisodeRecord",
    "FitConfig",
    "Graph",
    "HeadsConfig",
    "LocalConfig",
    "NavigationConfig",
    "Network",
    "NonFiniteLossError",
    "O4AAgent",
    "O4AConfig",
    "O4AModel",
    "O4AParams",
    "VisitedBuffer",
    "build_graph",
    "data",
    "evaluate",
    "export_o4a",
    "fit",
    "graph",
    "import_o4a",
    "load_dataset",
    "local_distance",
    "losses",
    "make_backbone",
    "make_evaluate",
    "make_forward_dynamics",
    "make_geodesic_regressor",
    "make_locomotion_head",
    "metrics",
    "navigate",
    "pipeline",
    "potential",
    "repulsor",
    "run_pipeline",
    "save_dataset",
    "shortest_paths",
    "siamese_loss",
    "summarize",
    "train",
]
