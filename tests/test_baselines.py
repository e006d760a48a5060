"""The baselines: samplers, graphs and tables against slow obvious versions, the agents' rules,
one compile for several mazes, and the maze glue (sweeps on validation mazes, --methods)."""

import dataclasses
import itertools
import json

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.sparse.csgraph import dijkstra

from experiments import cli, configs, maze_baselines
from o4a_jax import baselines, metrics, navigate, pipeline
from o4a_jax import data as data_lib
from o4a_jax.baselines import common, gcbc, sptm, ving
from o4a_jax.baselines import topological as topo
from o4a_jax.nets import BackboneConfig, HeadsConfig
from o4a_jax.train import FitConfig
from sims.maze import env, explore, layout

LOOP = "#######\n#.....#\n#.###.#\n#.....#\n#######\n"
OPEN = "#######\n#.....#\n#.....#\n#.....#\n#######\n"
BACKBONE = BackboneConfig(channels=(4,), strides=(2,), hidden=(8,), code_dim=4)
HEADS = HeadsConfig((8,), (8,), (8, 8))


def toy_data(
    lengths=(7, 12, 5), image_of=None, max_offset=None, with_images=True
) -> common.TrajectoryData:
    """Trajectories of the given lengths (tiny images, action = step % 9); every sample's image
    is its own unless ``image_of`` (N,) names which image each sample shows."""
    n = sum(lengths)
    traj = np.repeat(np.arange(len(lengths)), lengths).astype(np.int32)
    step = np.concatenate([np.arange(k) for k in lengths]).astype(np.int32)
    image = np.arange(n) if image_of is None else np.asarray(image_of)
    obs = np.zeros((n, 1, 2, 2, 3), np.uint8)
    obs[:, 0, 0, 0, 0], obs[:, 0, 0, 0, 1] = image % 256, image // 256
    ds = data_lib.Dataset(
        obs=obs,
        action=(step % 9).astype(np.int32),
        traj=traj,
        step=step,
        world=np.zeros(n, np.int32),
        pose=np.zeros((n, 3), np.float32),
        split=np.zeros(n, np.uint8),
        action_names=env.ACTION_NAMES,
        world_names=("w",),
    )
    return common.trajectory_data(ds, max_offset, with_images)


def tiny_maze(text=LOOP, name="loop"):
    return env.make_maze(layout.parse(text, name=name), image_size=14)


def maze_data(world, params, name, key, trajectories=2, steps=30):
    cfg = explore.ExploreConfig(num_trajectories=trajectories, steps_per_trajectory=steps)
    return explore.explore(world, params, key, cfg, name=name)


def pair_model(outputs):
    return common.make_pair_model(BACKBONE, HEADS, (1, 14, 14, 3), outputs)


def init_params(model, key):
    k_b, k_h = jax.random.split(key)
    return {"backbone": model.backbone.init(k_b), "head": model.head.init(k_h)["params"]}


def steer_model(key):
    model = pair_model(len(env.ACTION_NAMES) + 1)  # f-dagger: the actions + NOT_CONNECTED
    return model, init_params(model, key)


# --- samplers ----------------------------------------------------------------------------


@pytest.mark.parametrize("max_offset", [None, 3])
def test_hindsight_goals_are_future_samples_of_the_same_trajectory(max_offset):
    data = toy_data(with_images=False)  # GC-BC's data: no image ids are computed
    assert data.image_id is None and data.image_offsets is None
    with pytest.raises(ValueError, match="needs the image ids"):
        toy_data(max_offset=3, with_images=False)
    sample = jax.jit(gcbc.sample_hindsight_goals, static_argnums=(2, 3))
    anchor, goal = sample(data, jax.random.key(0), 4000, max_offset)
    anchor, goal = np.asarray(anchor), np.asarray(goal)
    first, last = np.asarray(data.traj_first), np.asarray(data.traj_last)
    assert (goal > anchor).all() and (first[goal] == first[anchor]).all()
    assert (goal <= last[anchor]).all()
    offsets = goal - anchor
    assert offsets.max() == (3 if max_offset else 11)  # the option bounds the horizon
    assert set(np.unique(offsets)) == set(range(1, offsets.max() + 1))


def test_reachability_pairs_follow_the_windows():
    data = toy_data((40, 70, 9))
    sample = jax.jit(sptm.sample_reachability_pairs, static_argnums=(2, 3, 4))
    anchor, pos, neg, valid = sample(data, jax.random.key(1), 4000, 4, 20)
    anchor, pos, neg, valid = map(np.asarray, (anchor, pos, neg, valid))
    first = np.asarray(data.traj_first)
    assert (np.abs(pos - anchor) <= 4).all() and (first[pos] == first[anchor]).all()
    assert np.abs(pos - anchor).max() == 4  # l bounds the positives
    temporal, ok = neg[:, 1], valid[:, 1]
    assert (first[temporal[ok]] == first[anchor[ok]]).all()
    assert (np.abs(temporal[ok] - anchor[ok]) >= 20).all()  # l x M bounds the negatives
    assert not ok[first[anchor] == 110].any()  # the 9-step trajectory has none 20 away
    assert (temporal[~ok] == anchor[~ok]).all()  # and points at a harmless index
    expect = (first[neg[:, 0]] != first[anchor]) | (np.abs(neg[:, 0] - anchor) >= 20)
    np.testing.assert_array_equal(valid[:, 0], expect)


def test_distance_pairs_have_clipped_temporal_targets():
    data = toy_data((40, 70, 9))
    sample = jax.jit(ving.sample_distance_pairs, static_argnums=(2, 3, 4, 5))
    src, dst, steps = sample(data, jax.random.key(2), 2000, 30, 500, 20.0)
    src, dst, steps = map(np.asarray, (src, dst, steps))
    first = np.asarray(data.traj_first)
    ahead = slice(0, 1500)
    assert (dst[ahead] >= src[ahead]).all() and (dst[ahead] - src[ahead] <= 30).all()
    same = first[dst] == first[src]
    np.testing.assert_allclose(steps[same], np.minimum(np.abs(dst - src), 20)[same])
    assert (steps[~same] == 20).all() and (~same[ahead]).sum() == 0
    assert (~same[1500:]).mean() > 0.3  # the uniform share reaches other trajectories


def test_image_ids_are_equal_exactly_for_pixel_identical_observations(monkeypatch):
    obs = np.random.default_rng(0).integers(0, 256, (6, 2, 3, 3, 3), dtype=np.uint8)
    obs[4], obs[5] = obs[1], obs[2]
    obs[3] = obs[0]
    obs[3, 1, 2, 2, 2] ^= 1  # one bit of one camera differs: another image
    expect = np.eye(6, dtype=bool)
    expect[1, 4] = expect[4, 1] = expect[2, 5] = expect[5, 2] = True
    ids = common.image_ids(obs)
    assert ids.dtype == np.int32 and ids.shape == (6,)
    np.testing.assert_array_equal(ids[:, None] == ids[None, :], expect)
    # hashes that all collide: the exact check notices and sorts the images themselves
    monkeypatch.setattr(common, "_row_hashes", lambda rows: np.zeros(len(rows), np.uint64))
    ids = common.image_ids(obs)
    np.testing.assert_array_equal(ids[:, None] == ids[None, :], expect)


def test_observed_offsets_are_the_fewest_steps_between_two_images_in_one_trajectory():
    rng = np.random.default_rng(3)
    lengths = (30, 45, 12)
    image = rng.integers(0, 9, sum(lengths))
    first, _ = common.trajectory_bounds(
        np.concatenate([np.r_[np.ones(k - 1, bool), False] for k in lengths])
    )
    table = common.observed_offsets(image, first, 6)
    expect = np.full((9, 9), 7)
    for i, j in itertools.product(range(len(image)), repeat=2):
        if first[i] == first[j] and abs(i - j) <= 6:
            expect[image[i], image[j]] = min(expect[image[i], image[j]], abs(i - j))
    np.testing.assert_array_equal(table, expect)
    assert common.observed_offsets(np.arange(20), np.zeros(20, int), 6) is None  # no recurrence
    assert common.observed_offsets(image, first, 6, max_images=8) is None  # too many images
    with pytest.raises(ValueError, match="max_offset"):
        common.observed_offsets(image, first, 255)


@pytest.mark.parametrize("table", [False, True])
def test_identical_images_are_never_negatives_and_are_zero_steps_apart(table):
    # Three trajectories through a 5-cell corridor: an image is a function of the cell, so
    # the same image recurs far apart in time and in other trajectories (a maze's aliasing).
    lengths = (40, 70, 9)
    cell = np.concatenate([np.arange(k) % 5 for k in lengths])
    data = toy_data(lengths, image_of=cell, max_offset=20 if table else None)
    assert (data.image_offsets is not None) == table
    anchor, _, neg, valid = jax.jit(sptm.sample_reachability_pairs, static_argnums=(2, 3, 4))(
        data, jax.random.key(1), 4000, 4, 20
    )
    anchor, neg, valid = map(np.asarray, (anchor, neg, valid))
    for k in range(2):
        assert not (valid[:, k] & (cell[neg[:, k]] == cell[anchor])).any()
        if not table:  # other images still count (the table: every cell is near, below)
            assert (valid[:, k] & (cell[neg[:, k]] != cell[anchor])).any()
    src, dst, steps = jax.jit(ving.sample_distance_pairs, static_argnums=(2, 3, 4, 5))(
        data, jax.random.key(2), 2000, 30, 500, 20.0
    )
    src, dst, steps = map(np.asarray, (src, dst, steps))
    same_image = cell[src] == cell[dst]
    assert same_image.sum() > 100 and (steps[same_image] == 0).all()
    assert (steps[~same_image] > 0).all()
    if table:  # every two cells of the corridor are seen within 4 steps: nothing is far
        assert not valid.any() and steps.max() <= 4
        ring = (cell[dst] - cell[src]) % 5
        np.testing.assert_array_equal(steps, np.minimum(ring, 5 - ring))


def test_a_recurring_image_table_labels_by_the_images_not_the_samples():
    # Two trajectories along 30 places; the second walks back from place 28 to 19 at its end,
    # 20 steps after it was at 19: time alone calls that pair far, the images say it is one.
    walk = np.r_[np.arange(30), np.arange(30), np.arange(28, 18, -1)]
    data = toy_data((30, 40), image_of=walk, max_offset=20)
    a = jnp.array([49, 35, 0])
    b = jnp.array([69, 40, 29])  # place 19 twice | place 5 vs 10 | place 0 vs 29
    np.testing.assert_array_equal(sptm.is_negative(data, a, b, 20), [False, False, True])
    plain = toy_data((30, 40), max_offset=20)  # the same walk with no recurring image
    assert plain.image_offsets is None
    np.testing.assert_array_equal(sptm.is_negative(plain, a, b, 20), [True, False, True])


def test_hardest_negatives_pick_the_best_scoring_valid_candidate():
    logits = jnp.array([[3.0, 1.0, 2.0], [0.5, 4.0, -1.0], [1.0, 2.0, 3.0]])
    ok = jnp.array([[False, True, True], [True, False, True], [False, False, False]])
    hard, valid = sptm.hardest_negatives(logits, ok)
    np.testing.assert_array_equal(hard[:2], [2.0, 0.5])
    np.testing.assert_array_equal(valid, [True, True, False])
    grad = jax.grad(lambda x: sptm.hardest_negatives(x, ok)[0][:2].sum())(logits)
    np.testing.assert_array_equal(grad, [[0, 0, 1], [1, 0, 0], [0, 0, 0]])


# --- graphs and tables against slow obvious versions ----------------------------------------


def naive_memory_graph(scores, node_image, traj_first, traj_last, cfg):
    """SPTM's edge rule by a plain double loop."""
    n = len(node_image)
    sym = 0.5 * (scores + scores.T)
    edges = set()
    for i in range(n - 1):
        if i < traj_last[i]:
            edges |= {(i, i + 1), (i + 1, i)}
    w = cfg.shortcut_window
    for i, j in itertools.combinations(range(n), 2):
        same = traj_first[i] == traj_first[j]
        if same and j - i <= cfg.min_shortcut_gap:
            continue
        if sym[node_image[i], node_image[j]] < cfg.shortcut_threshold:
            continue
        vals = [
            sym[node_image[i + s], node_image[j + s]]
            for s in range(-(w // 2), w - w // 2)
            if traj_first[i] <= i + s <= traj_last[i] and traj_first[j] <= j + s <= traj_last[j]
        ]
        if np.median(vals) >= cfg.shortcut_threshold:
            edges |= {(i, j), (j, i)}
    return edges


@pytest.mark.parametrize("gap, window", [(0, 1), (3, 1), (3, 4), (1, 6)])
def test_memory_graph_matches_the_naive_rule(gap, window):
    rng = np.random.default_rng(0)
    scores = rng.uniform(size=(5, 5)).astype(np.float32)
    node_image = rng.integers(0, 5, 26).astype(np.int32)
    first, last = common.trajectory_bounds(np.arange(26) % 13 != 12)  # two trajectories of 13
    cfg = sptm.SPTMGraphConfig(
        shortcut_threshold=0.55, min_shortcut_gap=gap, shortcut_window=window
    )
    g = sptm.build_memory_graph(scores, node_image, first, last, cfg)
    got = set(zip(g.src.tolist(), g.dst.tolist(), strict=True))
    assert got == naive_memory_graph(scores, node_image, first, last, cfg)
    assert (g.weight == 1).all() and g.num_nodes == 26 and g.num_images == 5


def test_shortcut_options_act():
    rng = np.random.default_rng(1)
    scores = rng.uniform(size=(5, 5)).astype(np.float32)
    node_image = rng.integers(0, 5, 26).astype(np.int32)
    first, last = common.trajectory_bounds(np.arange(26) % 13 != 12)
    count = {}
    for gap, window in [(0, 1), (6, 1), (0, 8)]:
        cfg = sptm.SPTMGraphConfig(0.55, gap, window)
        count[gap, window] = sptm.build_memory_graph(scores, node_image, first, last, cfg).num_edges
    assert count[0, 1] > count[6, 1] and count[0, 1] > count[0, 8]


def naive_sparsify(distance, node_image, threshold):
    kept, vertex_of = [], []
    for a in node_image:
        near = [
            (distance[node_image[k], a] + distance[a, node_image[k]], v)
            for v, k in enumerate(kept)
            if distance[node_image[k], a] < threshold and distance[a, node_image[k]] < threshold
        ]
        if near:
            vertex_of.append(min(near)[1])
        else:
            vertex_of.append(len(kept))
            kept.append(len(vertex_of) - 1)
    return kept, vertex_of


@pytest.mark.parametrize("sparsify_threshold, edge_threshold", [(2.0, 6.0), (6.0, 12.0)])
def test_ving_graph_matches_the_naive_rule(sparsify_threshold, edge_threshold):
    rng = np.random.default_rng(2)
    distance = rng.uniform(0, 20, size=(8, 8)).astype(np.float32)
    np.fill_diagonal(distance, 0.5)
    node_image = rng.integers(0, 8, 30).astype(np.int32)
    _, last = common.trajectory_bounds(np.arange(30) % 10 != 9)
    cfg = ving.ViNGGraphConfig(sparsify_threshold, edge_threshold)
    g = ving.build_graph(distance, node_image, last, cfg)
    kept, vertex_of = naive_sparsify(distance, node_image, sparsify_threshold)
    assert g.node_sample.tolist() == kept
    expect = {}
    img = node_image[kept]
    for a, b in itertools.product(range(len(kept)), repeat=2):
        if a != b and distance[img[a], img[b]] <= edge_threshold:
            expect[a, b] = distance[img[a], img[b]]
    for i in range(29):
        a, b = vertex_of[i], vertex_of[i + 1]
        if i < last[i] and a != b:
            expect[a, b] = distance[img[a], img[b]]
    got = dict(
        zip(zip(g.src.tolist(), g.dst.tolist(), strict=True), g.weight.tolist(), strict=True)
    )
    assert got.keys() == expect.keys()
    np.testing.assert_allclose([got[k] for k in expect], list(expect.values()), rtol=1e-6)


def test_next_hop_tables_match_scipy_dijkstra():
    rng = np.random.default_rng(3)
    v = 9
    src, dst = rng.integers(0, v, 30), rng.integers(0, v, 30)
    src, dst, w = topo.unique_edges(src, dst, rng.uniform(0.5, 3.0, 30), v)
    g = topo.TopologicalGraph(np.arange(v), np.arange(v), src, dst, w, v)
    next_hop, dist = topo.planning_tables(g)
    weight = {(a, b): c for a, b, c in zip(src.tolist(), dst.tolist(), w.tolist(), strict=True)}
    adj = g.adjacency()
    walk = jax.jit(topo.path_ahead, static_argnums=2)
    for u in range(v):
        d_u = dijkstra(adj, directed=True, indices=u)  # the oracle: one source at a time
        for goal in range(v):
            np.testing.assert_allclose(dist[goal, u], d_u[goal], rtol=1e-6)
            nh = int(next_hop[goal, u])
            if u == goal or not np.isfinite(d_u[goal]):
                assert nh == u
                continue
            # The hop is an edge of a shortest path, and following hops reaches the goal.
            np.testing.assert_allclose(weight[u, nh] + dist[goal, nh], d_u[goal], rtol=1e-5)
            path = np.asarray(walk(jnp.asarray(next_hop[goal]), jnp.int32(u), v))
            assert path[0] == u and path[-1] == goal
    for goal in range(v):  # one goal's row from one Dijkstra: the same table row
        np.testing.assert_array_equal(topo.goal_next_hops(g, goal), next_hop[goal])


def test_padded_arrays_lead_nowhere_and_keep_the_table():
    g = topo.TopologicalGraph(np.arange(3), np.array([0, 1, 0]), np.array([0, 1]),
                              np.array([1, 2]), np.ones(2, np.float32), 2)  # fmt: skip
    next_hop, _ = topo.planning_tables(g)
    arrays = topo.graph_arrays(g, np.ones((2, 4)), np.ones((2, 4)), np.zeros(3, int), next_hop)
    assert arrays.next_hop.shape == (256, 256) and arrays.next_hop.dtype == jnp.int16
    np.testing.assert_array_equal(np.asarray(arrays.next_hop)[:3, :3], next_hop)
    assert (np.asarray(arrays.next_hop)[:, 5] == 5).all() and not bool(arrays.node_valid[3])
    with pytest.raises(ValueError, match="padded sizes"):
        topo.graph_arrays(g, np.ones((2, 4)), np.ones((2, 4)), np.zeros(3, int), next_hop, 2)

    assert arrays.image_codes.shape == (32, 4) and not bool(arrays.image_valid[2])


def test_world_graph_keeps_only_the_images_its_vertices_show():
    rng = np.random.default_rng(4)
    codes, steer_codes = rng.normal(size=(6, 3)), rng.normal(size=(6, 2))
    world = topo.EncodedWorld(np.arange(6), np.zeros(6, int), np.full(6, 5), codes, steer_codes)
    shown = np.array([4, 1, 4, 5])  # images 0, 2 and 3 are on no vertex (sparsified away)
    g = topo.TopologicalGraph(np.array([0, 2, 3, 5]), shown, np.array([0, 1, 2]),
                              np.array([1, 2, 3]), np.ones(3, np.float32), 6)  # fmt: skip
    wg = world.with_graph(g)
    assert wg.graph.num_images == 3 and wg.image_codes.shape == (3, 3)
    np.testing.assert_array_equal(wg.image_codes[wg.graph.node_image], codes[shown])
    np.testing.assert_array_equal(wg.image_steer[wg.graph.node_image], steer_codes[shown])
    np.testing.assert_array_equal(wg.next_hop, topo.planning_tables(g)[0])


# --- agents --------------------------------------------------------------------------------


def test_random_agent_picks_free_moves_only():
    agent = baselines.RandomAgent(stop_action=0)
    free = jnp.zeros(9, bool).at[jnp.array([0, 3, 7])].set(True)
    state = agent.init(None, None, jax.random.key(0))
    seen = set()
    for _ in range(40):
        action, state = agent.act(None, state, None, free)
        seen.add(int(action))
    assert seen == {3, 7}
    action, _ = agent.act(None, state, None, jnp.zeros(9, bool).at[0].set(True))
    assert int(action) == 0  # nothing but STOP is free


def test_random_agent_with_oracle_stop_succeeds_on_a_tiny_maze():
    w, p = tiny_maze()
    starts, goals = w.sample_episodes(jax.random.key(0), 16, p, min_distance=2)
    agent = baselines.RandomAgent(w.stop_action)
    rec = navigate.evaluate(w, p, agent, None, starts, goals, jax.random.key(1), 400, True)
    m = metrics.summarize(rec)
    assert m["sr"] == 1.0 and m["stop_rate"] == 1.0 and m["spl"] < 1.0


@pytest.mark.parametrize("greedy", [True, False])
def test_gcbc_agent_moves_freely_and_never_stops(greedy):
    w, p = tiny_maze()
    model = pair_model(9)
    params = init_params(model, jax.random.key(0))
    agent = gcbc.GCBCAgent(model, 9, greedy=greedy, stop_action=0)
    obs = w.observe(w.reset_to(8), p)
    free = jnp.zeros(9, bool).at[jnp.array([0, 2, 5])].set(True)
    goal = w.goal_observation(jnp.int32(10), p)

    @jax.jit
    def first_action(key):
        return agent.act(params, agent.init(params, goal, key), obs, free)[0]

    actions = {int(first_action(jax.random.key(i))) for i in range(12)}
    assert actions <= {2, 5}
    assert len(actions) == (1 if greedy else 2)  # greedy is the argmax, sampling varies


@pytest.fixture(scope="module")
def networks():
    """Untrained networks shared by the agent tests: (steer, steer params, model, params)."""
    steer, steer_params = steer_model(jax.random.key(0))
    model = pair_model(1)
    return steer, steer_params, model, init_params(model, jax.random.key(1))


@pytest.fixture(scope="module")
def sptm_worlds(networks):
    """Two mazes of one shape with their SPTM graphs: [(world, params, trained, WorldGraph)]."""
    steer, steer_params, model, params = networks
    trained = sptm.SPTMModel(sptm.SPTMConfig(BACKBONE, HEADS), model, params, [])
    out = []
    for i, text in enumerate((LOOP, OPEN)):
        w, p = tiny_maze(text)
        ds = maze_data(w, p, "m", jax.random.key(i))
        out.append((w, p, trained, trained.world_graph(ds, steer, steer_params)))
    return out


def test_sptm_memory_stride_keeps_every_nth_sample(networks):
    """A strided memory holds every n-th sample of each trajectory, still chained in time."""
    steer, steer_params, model, params = networks
    w, p = tiny_maze(LOOP)
    ds = maze_data(w, p, "m", jax.random.key(0))
    graphs = {}
    for stride in (1, 3):
        cfg = sptm.SPTMConfig(BACKBONE, HEADS, graph=sptm.SPTMGraphConfig(memory_stride=stride))
        trained = sptm.SPTMModel(cfg, model, params, [])
        graphs[stride] = trained.world_graph(ds, steer, steer_params).graph
    kept = int(np.sum(ds.step % 3 == 0))
    assert graphs[1].num_nodes == len(ds) and graphs[3].num_nodes == kept
    # the temporal edges join consecutive kept samples of a trajectory, both ways
    chained = np.flatnonzero(data_lib.every_nth_step(ds, 3).transitions())
    pairs = set(zip(graphs[3].src.tolist(), graphs[3].dst.tolist(), strict=True))
    assert chained.size and all((i, i + 1) in pairs and (i + 1, i) in pairs for i in chained)
    with pytest.raises(ValueError, match="memory_stride"):
        sptm.SPTMGraphConfig(memory_stride=0)


def test_sptm_localisation_and_waypoints_follow_table_4_2():
    cfg = sptm.SPTMNavigationConfig(num_neighbours=3, local_threshold=0.6, window=(1, 3))
    agent = sptm.SPTMAgent(None, None, cfg)
    g = topo.TopologicalGraph(np.arange(8), np.arange(8), np.zeros(0, int), np.zeros(0, int),
                              np.zeros(0, np.float32), 8)  # fmt: skip
    first = np.array([0, 0, 0, 0, 4, 4, 4, 4])
    chain = np.broadcast_to(np.minimum(np.arange(8) + 1, 7), (8, 8))  # every goal: walk right
    arrays = topo.graph_arrays(g, np.zeros((8, 2)), np.zeros((8, 2)), first, chain)
    scores = (
        jnp.full(arrays.node_valid.shape, -jnp.inf)
        .at[:8]
        .set(jnp.array([0.1, 0.65, 0.2, 0.3, 0.9, 0.8, 0.7, 0.2]))
    )
    # First step: the best-scoring vertex; afterwards a local candidate (same trajectory,
    # within H_max steps) scoring >= s_local beats a better global one.
    assert int(agent.localise(arrays, scores, jnp.int32(-1))) == 4
    assert int(agent.localise(arrays, scores, jnp.int32(2))) == 4  # 1 is not among the top 3
    wide = dataclasses.replace(agent, config=dataclasses.replace(cfg, num_neighbours=5))
    assert int(wide.localise(arrays, scores, jnp.int32(2))) == 1
    strict = dataclasses.replace(wide, config=dataclasses.replace(wide.config, local_threshold=0.7))
    assert int(strict.localise(arrays, scores, jnp.int32(2))) == 4
    # Waypoint: the furthest of hops 1..3 ahead scoring >= s_reach (0.7), else hop H_min.
    row = arrays.next_hop[0]
    assert int(agent.waypoint(scores, row, jnp.int32(3))) == 6
    assert int(agent.waypoint(scores, row, jnp.int32(5))) == 6
    assert int(agent.waypoint(scores.at[4:7].set(0.0), row, jnp.int32(3))) == 4
    far = dataclasses.replace(agent, config=dataclasses.replace(cfg, window=(2, 2)))
    assert int(far.waypoint(scores, row, jnp.int32(3))) == 5
    lax = dataclasses.replace(agent, config=dataclasses.replace(cfg, reach_threshold=0.85))
    assert int(lax.waypoint(scores, row, jnp.int32(3))) == 4


@pytest.mark.parametrize("method", ["sptm", "ving"])
def test_graph_agents_move_freely_and_stop_by_their_threshold(method, networks, sptm_worlds):
    steer, steer_params, model, params = networks
    if method == "sptm":
        w, p, trained, world = sptm_worlds[0]
        never, always = 1.01, 0.0  # R is a probability
    else:
        w, p = tiny_maze()
        ds = maze_data(w, p, "m", jax.random.key(2))
        trained = ving.ViNGModel(ving.ViNGConfig(BACKBONE, HEADS), model, params, [])
        world = trained.world_graph(ds, steer, steer_params)
        never, always = -1.0, 20.0  # T is clipped to [0, d_max]
    agent = trained.agent(steer, stop_action=0)
    obs = w.observe(w.reset_to(8), p)
    free = jnp.zeros(9, bool).at[jnp.array([0, 3, 7])].set(True)
    goal = w.goal_observation(jnp.int32(10), p)

    @jax.jit
    def first_step(agent_params):
        return agent.act(agent_params, agent.init(agent_params, goal, jax.random.key(0)), obs, free)

    shown = np.unique(world.graph.node_image)  # the agent keeps the vertices' images only
    assert world.graph.num_images == len(shown) == world.image_codes.shape[0] == shown[-1] + 1
    for threshold, expect in ((never, {3, 7}), (always, {0})):
        action, state = first_step(trained.agent_params(world, steer_params, threshold))
        assert int(action) in expect
        assert 0 <= int(state.waypoint) < world.graph.num_nodes


def test_one_compiled_evaluate_serves_two_mazes(networks, sptm_worlds):
    steer, steer_params, _, _ = networks
    mazes = sptm_worlds
    padding = {
        "num_nodes": max(topo.padded_size(m[3].graph.num_nodes) for m in mazes),
        "num_images": max(
            topo.padded_size(m[3].graph.num_images, topo.IMAGE_BUCKET) for m in mazes
        ),
    }
    assert mazes[0][3].graph.num_images != mazes[1][3].graph.num_images
    agent = mazes[0][2].agent(steer, stop_action=0)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(world_params, agent_params, starts, goals, key):
        return navigate.evaluate(mazes[0][0], world_params, agent, agent_params, starts, goals,
                                 key, 6)  # fmt: skip

    for w, p, trained, world in mazes:
        agent_params = trained.agent_params(world, steer_params, 0.99, **padding)
        starts, goals = w.sample_episodes(jax.random.key(3), 4, p)
        rec = run(p, agent_params, starts, goals, jax.random.key(4))
        assert np.isfinite(np.asarray(rec.path_length)).all()


# --- training and the maze glue -----------------------------------------------------------


def tiny_dataset():
    parts, worlds = [], {}
    for i, (name, text) in enumerate((("tr", LOOP), ("va", OPEN), ("te", LOOP))):
        w, p = tiny_maze(text, name)
        worlds[name] = (w, p)
        parts.append(maze_data(w, p, name, jax.random.key(10 + i), trajectories=4, steps=20))
    return worlds, parts, {"tr": "train", "va": "val", "te": "test"}


@pytest.mark.parametrize("method", ["gcbc", "sptm", "ving"])
def test_training_runs_through_fit_with_checkpoints(tmp_path, method):
    _, parts, roles = tiny_dataset()
    ds = data_lib.concatenate(parts)
    small = {"batch_size": 4, "fit": FitConfig(2, 1, 0, 1)}
    train_fn, cfg = {
        "gcbc": (gcbc.train_gcbc, gcbc.GCBCConfig(BACKBONE, HEADS, **small)),
        "sptm": (sptm.train_sptm, sptm.SPTMConfig(BACKBONE, HEADS, hard_negatives=False, **small)),
        "ving": (ving.train_ving, ving.ViNGConfig(BACKBONE, HEADS, **small)),
    }[method]
    trained = train_fn(ds, {"tr": "train"}, cfg, jax.random.key(0), workdir=tmp_path)
    assert [h["step"] for h in trained.history] == [1, 2]
    assert all(np.isfinite(h[f"{method}/loss"]) for h in trained.history)
    assert (tmp_path / method).is_dir()
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(trained.params))
    if method == "sptm":  # without hard negatives: the random and temporal ones only
        assert all(h["sptm/hard_negatives"] == 0 for h in trained.history)


def fake_o4a(worlds, parts, key):
    """An untrained O4A model (the glue needs its interfaces, not its skill)."""
    cfg = pipeline.O4AConfig(backbone=BACKBONE, heads=HEADS)
    model = pipeline.O4AModel(cfg, 9, (1, 14, 14, 3), None, None, None, {}, {}, {}, [])
    backbone, locomotion, dynamics, geodesic = model.networks()
    ks = jax.random.split(key, 4)
    model.backbone = backbone.init(ks[0])
    model.locomotion = locomotion.init(ks[1])["params"]
    model.dynamics = dynamics.init(ks[2])["params"]
    model.geodesic = {"te": geodesic.init(ks[3])["params"]}
    return model


def test_evaluate_methods_tunes_on_validation_mazes_only(tmp_path):
    worlds, parts, roles = tiny_dataset()
    model = fake_o4a(worlds, parts, jax.random.key(0))
    exp = dataclasses.replace(configs.maze_tiny(), episodes=6, max_steps=5)
    exp = dataclasses.replace(exp, o4a=model.config)
    cfg = dataclasses.replace(configs.baselines_tiny(), sptm_stop_thresholds=(0.3, 0.8, 1.01))
    # l x M = 2 steps: in so small a maze every two images are seen within the default's gap.
    sptm_cfg = dataclasses.replace(cfg.sptm, positive_window=1, negative_factor=2)
    cfg = dataclasses.replace(cfg, sweep_episodes=5, sptm=sptm_cfg)
    methods = ("sptm",)
    rows = maze_baselines.evaluate_methods(
        methods, model, worlds, parts, roles, exp, tmp_path, jax.random.key(1), cfg
    )
    assert [(r["method"], r["maze"], r["seed"]) for r in rows] == [("sptm", "te", exp.seed)]
    for r in rows:
        assert {"sr", "ssr", "spl", "episodes", "cft", "dtg", "mean_steps"} <= set(r)
        assert r["episodes"] == 6
    sweeps = json.loads((tmp_path / "baseline_sweeps.json").read_text())
    assert [s["stop_threshold"] for s in sweeps] == [0.3, 0.8, 1.01]
    assert all([m["maze"] for m in s["mazes"]] == ["va"] for s in sweeps)  # val mazes only
    assert all(m["episodes"] == 5 for s in sweeps for m in s["mazes"])
    best = max(sweeps, key=lambda s: (s["mean"]["sr"], s["mean"]["spl"]))
    sptm_row = next(r for r in rows if r["method"] == "sptm")
    assert sptm_row["tuned"] == {"stop_threshold": best["stop_threshold"]}
    assert sptm_row["method_graph"]["nodes"] == 80  # every sample of the test maze is a vertex
    assert (tmp_path / "checkpoints" / "sptm").is_dir()
    assert (tmp_path / "checkpoints" / "waypoint_policy").is_dir()  # SPTM steers with L
    log = [json.loads(line) for line in (tmp_path / "baseline_metrics.jsonl").open()]
    hard = [r["sptm/hard_negatives"] for r in log if "sptm/hard_negatives" in r]
    assert hard and min(hard) > 0  # hard negatives are on by default


def test_ablations_switch_off_one_term_of_the_potential(tmp_path):
    worlds, parts, roles = tiny_dataset()
    model = fake_o4a(worlds, parts, jax.random.key(0))
    mazes = {"train": ["tr"], "val": ["va"], "test": ["te"]}
    datasets = dict(zip(worlds, parts, strict=True))
    for method, attractor, repulsors in (
        ("o4a", True, True),
        ("o4a_no_repulsors", True, False),
        ("o4a_no_attractor", False, True),
    ):
        prep = maze_baselines._prepare(method, model, None, datasets, roles, mazes, None, tmp_path,
                                       None)  # fmt: skip
        nav = prep.agent_for({}).config
        assert (nav.use_attractor, nav.use_repulsors) == (attractor, repulsors)
        assert not prep.oracle_stop and not prep.sweep
    prep = maze_baselines._prepare("random", model, None, datasets, roles, mazes, None, tmp_path,
                                   None)  # fmt: skip
    assert prep.oracle_stop and prep.params_for("te", {}) is None


def test_methods_parsing(capsys):
    assert maze_baselines.parse_methods("o4a, sptm,o4a") == ("o4a", "sptm")
    with pytest.raises(ValueError, match="unknown method.*bogus.*choose from o4a, random"):
        maze_baselines.parse_methods("o4a,bogus")
    with pytest.raises(ValueError, match="no method"):
        maze_baselines.parse_methods(" , ")
    with pytest.raises(SystemExit) as e:
        cli.main(["maze", "--methods", "o4a,bogus"])
    assert e.value.code == 2 and "unknown method(s) bogus" in capsys.readouterr().err


def test_evaluation_can_select_by_another_metric_than_the_loss():
    data = toy_data((40, 70, 9))

    def loss_fn(params, batch_stats, data, key, train):
        loss = jnp.sum(params["w"] ** 2)
        return loss, (batch_stats, {"loss": loss, "error": 1.0 - params["w"][0]})

    state = type("S", (), {"params": {"w": jnp.array([0.25, 1.0])}, "batch_stats": None})
    plain = common.make_eval(loss_fn, data, jax.random.key(0), num_batches=2)(state)
    assert float(plain["val_loss"]) == pytest.approx(1.0625) and "val_objective" not in plain
    chosen = common.make_eval(loss_fn, data, jax.random.key(0), 2, select="error")(state)
    assert float(chosen["val_loss"]) == pytest.approx(0.75)
    assert float(chosen["val_objective"]) == pytest.approx(1.0625)
    with pytest.raises(KeyError, match="not a metric"):
        common.make_eval(loss_fn, data, jax.random.key(0), 2, select="acc")(state)


def test_waypoint_controller_is_a_short_horizon_policy_or_f_dagger(tmp_path):
    from experiments import baseline_methods

    worlds, parts, roles = tiny_dataset()
    ds = data_lib.concatenate(parts)
    model = fake_o4a(worlds, parts, jax.random.key(0))
    cfg = configs.baselines_tiny()
    log = baseline_methods.jsonl_log(tmp_path / "log.jsonl")
    with pytest.raises(ValueError, match="waypoint_offset"):
        dataclasses.replace(cfg, waypoint_offset=0)

    # None: O4A's own h and f-dagger, untouched.
    off = dataclasses.replace(cfg, waypoint_offset=None)
    steer, params = baseline_methods.waypoint_controller(
        model, ds, roles, off, tmp_path, log, jax.random.key(1)
    )
    assert params["head"] is model.locomotion and params["backbone"] is model.backbone
    assert not (tmp_path / "waypoint_policy").exists()

    # An offset: a policy of its own, trained on goals at most that many steps ahead, saved
    # apart from GC-BC's, and resumed (not retrained) by a second caller.
    on = dataclasses.replace(cfg, waypoint_offset=3)
    steer, params = baseline_methods.waypoint_controller(
        model, ds, roles, on, tmp_path, log, jax.random.key(1)
    )
    assert (tmp_path / "waypoint_policy").is_dir() and not (tmp_path / "gcbc").exists()
    x = steer.encode(params, parts[0].obs[:1])[0]
    logits = steer.pair(params["head"], x, x)
    assert logits.shape == (len(parts[0].action_names),)  # the actions, no NOT_CONNECTED
    logged = [json.loads(line) for line in (tmp_path / "log.jsonl").open()]
    assert any("waypoint_policy/loss" in r for r in logged)
    _, again = baseline_methods.waypoint_controller(
        model, ds, roles, on, tmp_path, log, jax.random.key(2)
    )
    chex.assert_trees_all_equal(again, params)
