"""Tests of the follower graph (Section 2.1, Remark 10; docs/paper.md section 1).

The expected values are computed here, independently of ``controller.graph``:
acceptance from the eigenvalues of ``L + B`` (numpy), the unreachable followers from a
boolean transitive closure, the brackets of eqs. (7)/(9) from a matrix product.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import Graph, GraphError

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"
FAST = settings(max_examples=150, deadline=None)

weight = st.floats(min_value=0.05, max_value=1.0, allow_nan=False, allow_infinity=False)


@st.composite
def graphs(draw, n_min: int = 1, n_max: int = 8):
    """A random directed weighted graph: (A, b) with a_ij in {0} U [0.05, 1], some b_i = 0.

    ``density`` sets the edge probability and ``pin_density`` the pinning probability,
    so the sample covers empty, sparse and complete graphs, unpinned and fully pinned.
    """
    n = draw(st.integers(n_min, n_max))
    density = draw(st.floats(0.0, 1.0))
    pin_density = draw(st.floats(0.0, 1.0))
    a = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if i != j and draw(st.floats(0.0, 1.0)) < density:
                a[i, j] = draw(weight)
    b = np.array([draw(weight) if draw(st.floats(0.0, 1.0)) < pin_density else 0.0 for _ in range(n)])
    return a, b


@st.composite
def reachable_graphs(draw, n_max: int = 8):
    """A random graph in which every follower is reachable (the pinning is patched up).

    Following a random order, a follower that nothing upstream reaches gets an edge from
    an earlier follower in the order (or, for the first, a pin), so the graph stays random
    but is always accepted.
    """
    a, b = draw(graphs(n_max=n_max))
    n = a.shape[0]
    order = draw(st.permutations(range(n)))
    if not b[order[0]] > 0:
        b[order[0]] = draw(weight)
    for pos, i in enumerate(order[1:], start=1):
        j = order[draw(st.integers(0, pos - 1))]
        if a[i, j] == 0:
            a[i, j] = draw(weight)
    return a, b


def reference_unreachable(a: np.ndarray, b: np.ndarray) -> set[int]:
    """Followers (0-based) with no directed path from the leader, by boolean closure.

    ``hear[i, j]`` is True when i receives from j directly (a_ij > 0) or is j; squaring
    it ``ceil(log2 n)`` times gives "i receives from j through any path".  Follower i is
    reached when it hears, through some path, a follower j with b_j > 0.
    """
    n = a.shape[0]
    hear = (a > 0) | np.eye(n, dtype=bool)
    for _ in range(max(1, int(np.ceil(np.log2(max(n, 2)))))):
        hear = (hear.astype(np.int64) @ hear.astype(np.int64)) > 0
    reached = (hear & (b > 0)[None, :]).any(axis=1)
    return {i for i in range(n) if not reached[i]}


def laplacian(a: np.ndarray) -> np.ndarray:
    return np.diag(a.sum(axis=1)) - a


def numbers_in_message(msg: str) -> set[int]:
    m = re.search(r"followers? ((?:\d+)(?:, \d+)*)", msg)
    assert m, f"no follower list in {msg!r}"
    return {int(s) for s in m.group(1).split(", ")}


# ------------------------------------------------------------------ acceptance
@FAST
@given(graphs())
def test_accepted_iff_eigenvalues_of_l_plus_b_have_positive_real_part(g):
    a, b = g
    eig = np.linalg.eigvals(laplacian(a) + np.diag(b))
    # By Gershgorin every eigenvalue has Re >= 0 and Re = 0 only at 0; an exact 0 is
    # computed as roundoff (~1e-16 here), a true one is far above this threshold.
    positive = bool(np.all(eig.real > 1e-12))
    unreachable = reference_unreachable(a, b)
    assert positive == (not unreachable)  # the two references agree with each other
    if positive:
        graph = Graph(a, b)
        assert graph.n == a.shape[0]
    else:
        with pytest.raises(GraphError) as info:
            Graph(a, b)
        assert numbers_in_message(str(info.value)) == {i + 1 for i in unreachable}


def test_unreachable_message_examples():
    # 3 -> hears 2 -> hears 1 (pinned); 4 hears nobody: only follower 4 is unreachable
    a = np.zeros((4, 4))
    a[1, 0], a[2, 1] = 0.5, 0.5
    with pytest.raises(GraphError, match=r"followers 4 \(numbered from 1\)"):
        Graph(a, [1.0, 0, 0, 0])
    # 1 and 2 hear each other but nobody upstream is pinned; 3 is pinned; 4 hears 3
    a = np.zeros((4, 4))
    a[0, 1] = a[1, 0] = 1.0
    a[3, 2] = 0.2
    with pytest.raises(GraphError) as info:
        Graph(a, [0, 0, 0.3, 0])
    assert numbers_in_message(str(info.value)) == {1, 2}
    # the direction matters: 2 hears 1 (pinned) is fine, 1 hears 2 (pinned 1 absent) is not
    Graph([[0, 0], [1, 0]], [1, 0])
    with pytest.raises(GraphError) as info:
        Graph([[0, 1], [0, 0]], [1, 0])
    assert numbers_in_message(str(info.value)) == {2}


def test_paper_graph_is_accepted_although_not_symmetric():
    raw = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    a = np.array(raw["graph"]["adjacency"])
    b = np.array(raw["graph"]["pinning"])
    assert not np.array_equal(a, a.T)  # eq. (37): a_23 = 0.3, a_32 = 0.2
    assert a[1, 2] == 0.3 and a[2, 1] == 0.2
    g = Graph(a, b)
    np.testing.assert_array_equal(g.adjacency, a)
    np.testing.assert_array_equal(g.pinning, [0.3, 0, 0, 0.3])
    assert [g.pinned(i) for i in range(4)] == [True, False, False, True]
    assert np.all(np.linalg.eigvals(g.lb).real > 0)


# ------------------------------------------------------------------ structure
@FAST
@given(reachable_graphs())
def test_laplacian_and_in_neighbours(g):
    a, b = g
    graph = Graph(a, b)
    n = a.shape[0]
    for i in range(n):
        # l_ii = sum_j a_ij; the summation order may differ by an ulp or two
        assert graph.laplacian[i, i] == pytest.approx(sum(a[i, j] for j in range(n)), rel=1e-14, abs=0)
        for j in range(n):
            if j != i:
                assert graph.laplacian[i, j] == -a[i, j]
        assert graph.in_neighbours(i) == tuple(j for j in range(n) if a[i, j] > 0)
        assert graph.pinned(i) == (b[i] > 0)
    np.testing.assert_array_equal(graph.lb, graph.laplacian + np.diag(b))


# ------------------------------------------------------------------ brackets
@FAST
@given(reachable_graphs(), st.integers(1, 3), st.integers(0, 2**32 - 1))
def test_disagreement_matches_matrix_form_and_each_row_bit_for_bit(g, m, seed):
    a, b = g
    graph = Graph(a, b)
    n = a.shape[0]
    rng = np.random.default_rng(seed)
    z = rng.uniform(-3, 3, size=(n, m))
    z0 = rng.uniform(-3, 3, size=m)
    got = graph.disagreement(z, z0)
    assert got.shape == (n, m)
    # sum_j l_ij z_j + b_i (z_i - z0), eqs. (7)/(9)
    expected = (laplacian(a) + np.diag(b)) @ z - b[:, None] * z0[None, :]
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
    for i in range(n):
        row = graph.row_disagreement(i, z[i], {j: z[j] for j in graph.in_neighbours(i)}, z0 if b[i] > 0 else None)
        assert np.array_equal(row, got[i]), (i, row, got[i])


def dense_brackets(a, b, z, z0):
    """The brackets by the dense path, written here: every row scans all n columns in
    ascending order and adds ``a_ij (z_i - z_j)`` where ``a_ij > 0``, after the pin term."""
    out = np.empty_like(z)
    for i in range(a.shape[0]):
        acc = b[i] * (z[i] - z0) if b[i] > 0 else np.zeros_like(z[i])
        for j in range(a.shape[0]):
            if a[i, j] > 0:
                acc = acc + a[i, j] * (z[i] - z[j])
        out[i] = acc
    return out


@FAST
@given(reachable_graphs(), st.integers(1, 3), st.integers(0, 2**32 - 1))
def test_sparse_brackets_equal_the_dense_path_bit_for_bit_and_edges_build_the_same_graph(g, m, seed):
    """Issue 12: the CSR arithmetic (O(edges) per call) gives the dense path's values bit
    for bit, and a graph given as an edge list (in any order) is the graph of its matrix."""
    a, b = g
    rng = np.random.default_rng(seed)
    rows, cols = np.nonzero(a)
    order = rng.permutation(rows.size)
    dense, sparse = Graph(a, b), Graph.from_edges(a.shape[0], rows[order], cols[order], a[rows, cols][order], b)
    for name in ("indptr", "indices", "weights", "pinning", "adjacency", "degree"):
        assert np.array_equal(getattr(dense, name), getattr(sparse, name)), name
    assert dense.edges == sparse.edges == rows.size
    z = rng.uniform(-3, 3, size=(a.shape[0], m))
    z0 = rng.uniform(-3, 3, size=m)
    want = dense_brackets(a, b, z, z0)
    assert np.array_equal(sparse.disagreement(z, z0), want)
    assert np.array_equal(dense.disagreement(z, z0), want)
    for i in range(a.shape[0]):
        for j in range(a.shape[0]):
            assert sparse.weight(i, j) == a[i, j]
        assert sparse.out_neighbours(i) == tuple(int(k) for k in np.flatnonzero(a[:, i] > 0))


@pytest.mark.parametrize(
    "rows, cols, weights, pattern",
    [
        ([0, 1], [1, 1], [1.0, 1.0], r"edge 1 -> 1: the graph is simple, no self-loops"),
        ([1, 1], [0, 0], [1.0, 0.5], r"edge 1 <- 0 given twice"),
        ([1], [2], [1.0], r"every follower must be in 0\.\.1"),
        ([1], [0], [0.0], r"every weight must be a finite number > 0"),
        ([1], [0], [float("nan")], r"every weight must be a finite number > 0"),
        ([1, 0], [0], [1.0], r"edges: 2 rows, 1 columns and 1 weights"),
    ],
)
def test_bad_edge_lists_raise_graph_error_naming_the_problem(rows, cols, weights, pattern):
    with pytest.raises(GraphError, match=pattern):
        Graph.from_edges(2, rows, cols, weights, [1.0, 0.0])


@FAST
@given(reachable_graphs(), st.integers(1, 4), st.integers(0, 2**32 - 1), st.booleans())
def test_the_compiled_row_brackets_equal_row_disagreement_bit_for_bit(g, m, seed, reweight):
    """What a controller process computes (:class:`controller.graph.RowBrackets`, one
    compiled call) is what :meth:`Graph.row_disagreement` computes, bit for bit, for the
    states, the velocities and the estimate, with nominal weights or the stale policy's."""
    a, b = g
    graph = Graph(a, b)
    n = a.shape[0]
    rng = np.random.default_rng(seed)
    x, v, w = (rng.uniform(-3, 3, size=(n, m)) for _ in range(3))
    x0, v0 = rng.uniform(-3, 3, size=m), rng.uniform(-3, 3, size=m)
    for i in range(n):
        rb = graph.row_brackets(i, m)
        nbrs = graph.in_neighbours(i)
        wx = {j: float(rng.uniform(0, 2)) for j in nbrs} if reweight else None
        bx = float(rng.uniform(0, 2)) if reweight and b[i] > 0 else None
        if reweight:
            rb.set_weights(wx, b[i] if bx is None else bx, wx, b[i] if bx is None else bx)
        for r, j in enumerate(nbrs):
            rb.nx[r], rb.nv[r], rb.nw[r] = x[j], v[j], w[j]
        rb.x0[:], rb.v0[:] = x0, v0
        rb(x[i], v[i], w[i])
        lead = b[i] > 0
        for got, z, z_lead in ((rb.ex, x, x0), (rb.evc, v, v0), (rb.ew, w, v0)):
            want = graph.row_disagreement(i, z[i], {j: z[j] for j in nbrs}, z_lead if lead else None, wx, bx)
            assert np.array_equal(got[0], want), (i, got, want)


def test_disagreement_hand_example():
    # 2 hears 1 with 0.5; 1 pinned with 2: e_1 = 2 (z1 - z0), e_2 = 0.5 (z2 - z1)
    graph = Graph([[0, 0], [0.5, 0]], [2.0, 0])
    got = graph.disagreement(np.array([[1.0], [4.0]]), np.array([0.25]))
    np.testing.assert_array_equal(got, [[1.5], [1.5]])


def test_row_disagreement_of_pinned_follower_needs_the_leader_value():
    graph = Graph([[0, 0], [0.5, 0]], [2.0, 0])
    with pytest.raises(GraphError, match="follower 1"):
        graph.row_disagreement(0, np.zeros(1), {}, None)


def test_disagreement_rejects_wrong_shapes():
    graph = Graph([[0, 0], [0.5, 0]], [2.0, 0])
    with pytest.raises(GraphError, match="disagreement"):
        graph.disagreement(np.zeros((3, 1)), np.zeros(1))
    with pytest.raises(GraphError, match="disagreement"):
        graph.disagreement(np.zeros((2, 2)), np.zeros(1))


# ------------------------------------------------------------------ bad input
GOOD_A = [[0.0, 0.2], [0.3, 0.0]]


@pytest.mark.parametrize(
    "adjacency, pinning, pattern",
    [
        ([[0.0, 0.2, 0.1], [0.3, 0.0, 0.1]], [1, 1], r"adjacency: expected a square"),
        ([0.0, 0.2], [1, 1], r"adjacency: expected a square"),
        ([[0.0, -0.2], [0.3, 0.0]], [1, 1], r"adjacency\[0\]\[1\] = -0.2: weights must be >= 0"),
        ([[0.5, 0.2], [0.3, 0.0]], [1, 1], r"adjacency\[0\]\[0\] = 0.5: .*no self-loops"),
        ([[0.0, float("nan")], [0.3, 0.0]], [1, 1], r"adjacency: .*finite"),
        ([[0.0, float("inf")], [0.3, 0.0]], [1, 1], r"adjacency: .*finite"),
        (GOOD_A, [1.0, float("nan")], r"pinning: .*finite"),
        (GOOD_A, [1.0, -0.5], r"pinning\[1\] = -0.5: gains must be >= 0"),
        (GOOD_A, [1.0, 0.0, 1.0], r"pinning: expected 2 gains .* got 3"),
        (GOOD_A, [1.0], r"pinning: expected 2 gains .* got 1"),
    ],
)
def test_bad_input_raises_graph_error_naming_the_problem(adjacency, pinning, pattern):
    with pytest.raises(GraphError, match=pattern):
        Graph(adjacency, pinning)


def test_graph_error_is_a_value_error():
    assert issubclass(GraphError, ValueError)


@pytest.mark.parametrize(
    "adjacency, pinning, name",
    [
        ([[0.0, 0.2], [0.3]], [1, 1], "adjacency"),
        ([[0.0, "x"], [0.3, 0.0]], [1, 1], "adjacency"),
        (GOOD_A, ["a", 1], "pinning"),
    ],
)
def test_ragged_or_non_numeric_input_raises_graph_error(adjacency, pinning, name):
    with pytest.raises(GraphError, match=name):
        Graph(adjacency, pinning)
