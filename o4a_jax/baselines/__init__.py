"""The thesis's baselines (4.3.2.3), as agents with O4A's ``init`` / ``act`` interface.

Every agent runs in :func:`o4a_jax.navigate.evaluate`; the learned ones use O4A's backbone
architecture (same capacity) and the world's collision checking (``free_actions``):

- :class:`RandomAgent`: uniform over the free moves; STOP by the oracle (``oracle_stop=True``).
- GC-BC with hindsight relabelling (:mod:`o4a_jax.baselines.gcbc`); STOP by the oracle.
- SPTM (:mod:`o4a_jax.baselines.sptm`): reachability network, memory graph with visual
  shortcuts, waypoints, O4A's locomotion head as controller, STOP by a reachability threshold.
- ViNG (:mod:`o4a_jax.baselines.ving`): temporal-distance regressor, sparsified weighted graph,
  O4A's locomotion head as controller, STOP by a distance threshold.

The O4A ablations (without p-, without p+) are ``NavigationConfig(use_repulsors=False)`` and
``NavigationConfig(use_attractor=False)`` on a trained O4A model.
"""

from o4a_jax.baselines import common, gcbc, sptm, topological, ving
from o4a_jax.baselines.common import PairModel, TrajectoryData, trajectory_data
from o4a_jax.baselines.gcbc import GCBCAgent, GCBCConfig, GCBCModel, train_gcbc
from o4a_jax.baselines.random_agent import RandomAgent
from o4a_jax.baselines.sptm import (
    SPTMAgent,
    SPTMConfig,
    SPTMGraphConfig,
    SPTMModel,
    SPTMNavigationConfig,
    train_sptm,
)
from o4a_jax.baselines.topological import GraphArrays, TopologicalGraph, WorldGraph
from o4a_jax.baselines.ving import ViNGAgent, ViNGConfig, ViNGGraphConfig, ViNGModel, train_ving

__all__ = [
    "GCBCAgent",
    "GCBCConfig",
    "GCBCModel",
    "GraphArrays",
    "PairModel",
    "RandomAgent",
    "SPTMAgent",
    "SPTMConfig",
    "SPTMGraphConfig",
    "SPTMModel",
    "SPTMNavigationConfig",
    "TopologicalGraph",
    "TrajectoryData",
    "ViNGAgent",
    "ViNGConfig",
    "ViNGGraphConfig",
    "ViNGModel",
    "WorldGraph",
    "common",
    "gcbc",
    "sptm",
    "topological",
    "train_gcbc",
    "train_sptm",
    "train_ving",
    "trajectory_data",
    "ving",
]
