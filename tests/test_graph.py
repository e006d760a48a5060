import jax
import jax.numpy as jnp
import numpy as np
import pytest

from o4a_jax import graph
from o4a_jax.nets import HeadsConfig, make_locomotion_head

NOT_CONNECTED = 3


@pytest.fixture
def pair_fn():
    head = make_locomotion_head(HeadsConfig(locomotion_hidden=(16, 16)), 4, NOT_CONNECTED + 1)
    return lambda params, s, t: head.apply(params, s, t), head.init(jax.random.key(0))


def test_blockwise_matches_naive_double_loop(pair_fn):
    fn, params = pair_fn
    codes = np.asarray(jax.random.normal(jax.random.key(1), (23, 4)))
    naive = graph.naive_connections(fn, params, codes, NOT_CONNECTED)
    # Block sizes that do not divide the node count, and a tiny pair budget.
    classes = graph.predict_classes_blockwise(
        fn, params, codes, codes, block_rows=5, pairs_per_chunk=50
    )
    r, c = np.nonzero(classes < NOT_CONNECTED)
    fast = {(int(a), int(b), int(classes[a, b])) for a, b in zip(r, c, strict=True) if a != b}
    assert fast == naive
    assert len(naive) > 0  # the random head connects some pairs: the check is not vacuous


def test_build_graph_keeps_chain_and_predicted_edges(pair_fn):
    fn, params = pair_fn
    codes = np.asarray(jax.random.normal(jax.random.key(2), (12, 4)))
    node_of_sample = np.array([0, 1, 2, 3, 1, 4, 5, 6, 7, 8, 9, 10, 11], np.int32)
    first = np.array([0, 1, 2, 3, 5, 6, 7, 8, 9, 10, 11, 12], np.int32)
    transitions = np.ones(13, bool)
    transitions[-1] = False
    g = graph.build_graph(
        fn,
        params,
        codes,
        node_of_sample,
        first,
        transitions,
        np.ones(13, np.int32),
        NOT_CONNECTED,
        block_rows=4,
    )
    pairs = set(zip(g.src.tolist(), g.dst.tolist(), strict=True))
    chain = {(int(node_of_sample[i]), int(node_of_sample[i + 1])) for i in range(12)}
    assert chain <= pairs
    assert {
        (s, t) for s, t, _ in graph.naive_connections(fn, params, codes, NOT_CONNECTED)
    } <= pairs
    assert len(pairs) == g.num_edges  # no duplicates
    assert (g.src != g.dst).all() and (g.weight >= graph.MIN_WEIGHT).all()
    np.testing.assert_allclose(
        g.weight, np.maximum(np.linalg.norm(codes[g.src] - codes[g.dst], axis=1), 1e-6), rtol=1e-5
    )
    assert g.is_chain.sum() == len(chain)


def test_closure_max_distance_drops_far_closures_only(pair_fn):
    fn, params = pair_fn
    codes = np.asarray(3.0 * jax.random.normal(jax.random.key(2), (12, 4)))
    node_of_sample = np.arange(12, dtype=np.int32)
    transitions = np.ones(12, bool)
    transitions[-1] = False
    args = (fn, params, codes, node_of_sample, node_of_sample, transitions)
    args += (np.ones(12, np.int32), NOT_CONNECTED)
    full = graph.build_graph(*args, block_rows=4)
    radius = float(np.median(full.weight[~full.is_chain]))
    kept = graph.build_graph(*args, block_rows=4, closure_max_distance=radius)
    closures = ~kept.is_chain
    assert closures.sum() < (~full.is_chain).sum()  # the filter removed some: not vacuous
    # Scoring only the pairs within the radius gives the closures of scoring all and filtering.
    near = ~full.is_chain & (np.linalg.norm(codes[full.src] - codes[full.dst], axis=1) <= radius)

    def triples(g, m):
        return set(zip(g.src[m].tolist(), g.dst[m].tolist(), g.action[m].tolist(), strict=True))

    assert triples(kept, closures) == triples(full, near)
    assert closures.any() and (kept.weight[closures] <= radius + 1e-6).all()
    # Every recorded transition stays, however far apart its codes are.
    far_chain = full.is_chain & (full.weight > radius)
    assert far_chain.any() and kept.is_chain.sum() == full.is_chain.sum()
    with pytest.raises(ValueError, match="closure_max_distance"):
        graph.build_graph(*args, closure_max_distance=0.0)


def test_pairs_within_matches_brute_force():
    codes = np.asarray(jax.random.normal(jax.random.key(4), (37, 3)))
    radius = 1.2
    src, dst = graph.pairs_within(codes, radius, block_rows=8)
    d = np.linalg.norm(codes[:, None] - codes[None], axis=-1)
    want = {(s, t) for s, t in zip(*np.nonzero(d <= radius), strict=True) if s != t}
    assert set(zip(src.tolist(), dst.tolist(), strict=True)) == want and len(src) == len(want)
    assert 0 < len(want) < 37 * 36  # some pairs in, some out
    empty = graph.pairs_within(codes, 1e-9)
    assert empty[0].size == 0 and empty[0].dtype == np.int64


def test_classify_pairs_matches_blockwise(pair_fn):
    fn, params = pair_fn
    codes = np.asarray(jax.random.normal(jax.random.key(5), (19, 4)))
    full = graph.predict_classes_blockwise(fn, params, codes, codes, block_rows=4)
    src, dst = np.nonzero(np.ones((19, 19), bool))
    got = graph.classify_pairs(fn, params, codes, src, dst, chunk=256)
    np.testing.assert_array_equal(got, full[src, dst])
    assert len(np.unique(got)) > 1


def test_closures_per_action_keeps_the_nearest_per_source_and_action(pair_fn):
    fn, params = pair_fn
    codes = np.asarray(0.3 * jax.random.normal(jax.random.key(3), (16, 4)))
    nodes = np.arange(16, dtype=np.int32)
    transitions = np.zeros(16, bool)  # no chain: every edge is a closure
    args = (fn, params, codes, nodes, nodes, transitions, np.zeros(16, np.int32), NOT_CONNECTED)
    full = graph.build_graph(*args, block_rows=4)
    kept = graph.build_graph(*args, block_rows=4, closures_per_action=1)
    groups = {}
    for s, t, a, w in zip(full.src, full.dst, full.action, full.weight, strict=True):
        groups.setdefault((int(s), int(a)), []).append((float(w), int(t)))
    assert max(len(v) for v in groups.values()) > 1  # the cap has something to remove
    want = {(s, min(v)[1]) for (s, _), v in groups.items()}
    assert set(zip(kept.src.tolist(), kept.dst.tolist(), strict=True)) == want
    with pytest.raises(ValueError, match="closures_per_action"):
        graph.build_graph(*args, closures_per_action=0)


def test_unique_observations_merges_identical_images():
    obs = np.zeros((5, 1, 2, 2, 3), np.uint8)
    obs[1] = 1
    obs[3] = 1
    obs[4] = 2
    first, inverse = graph.unique_observations(obs)
    assert first.tolist() == [0, 1, 4]
    assert inverse.tolist() == [0, 1, 0, 1, 2]


def test_shortest_paths_directed():
    g = graph.Graph(
        codes=np.zeros((3, 2), np.float32),
        node_of_sample=np.arange(3, dtype=np.int32),
        first_sample=np.arange(3, dtype=np.int32),
        src=np.array([0, 1], np.int32),
        dst=np.array([1, 2], np.int32),
        weight=np.array([1.0, 2.5], np.float32),
        action=np.zeros(2, np.int32),
        is_chain=np.ones(2, bool),
        observed_action=np.zeros(2, np.int32),
    )
    d = graph.shortest_paths(g)
    np.testing.assert_allclose(d[0], [0.0, 1.0, 3.5])
    assert np.isinf(d[2, 0])  # directed: no way back
    np.testing.assert_allclose(graph.shortest_paths(g, np.array([1])), [[np.inf, 0.0, 2.5]])


def test_shortest_paths_to_is_the_transposed_table():
    rng = np.random.default_rng(0)
    n, e = 30, 90
    src, dst = rng.integers(0, n, e), rng.integers(0, n, e)
    keep = src != dst
    pairs = np.unique(np.c_[src[keep], dst[keep]], axis=0)
    g = graph.Graph(
        codes=np.zeros((n, 2), np.float32),
        node_of_sample=np.arange(n, dtype=np.int32),
        first_sample=np.arange(n, dtype=np.int32),
        src=pairs[:, 0].astype(np.int32),
        dst=pairs[:, 1].astype(np.int32),
        weight=rng.uniform(0.5, 2.0, len(pairs)).astype(np.float32),
        action=np.zeros(len(pairs), np.int32),
        is_chain=np.zeros(len(pairs), bool),
        observed_action=np.full(len(pairs), -1, np.int32),
    )
    goals = np.array([3, 17, 29])
    np.testing.assert_array_equal(
        graph.shortest_paths_to(g, goals), graph.shortest_paths(g)[:, goals].T
    )


def test_blockwise_scales_without_quadratic_logits(pair_fn):
    # 3,000 nodes: 9M pairs would be 144 MB of float32 logits; blocks keep device memory small.
    fn, params = pair_fn
    codes = jnp.zeros((3000, 4))
    seen = 0
    for _, block in graph.iter_class_blocks(fn, params, codes[:64], codes, block_rows=32):
        assert block.dtype == np.int8 and block.shape[1] == 3000
        seen += block.shape[0]
    assert seen == 64
