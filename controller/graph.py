"""Communication graph of the followers and the leader (Section 2.1, Remark 10).

``a_ij > 0`` means follower i receives from follower j (i's controller needs j's
data); ``b_i > 0`` means follower i receives from the leader.  The paper assumes an
undirected graph, yet its own Section 4 matrix (eq. 37) is not symmetric, so directed
weighted graphs are supported.  What tracking needs is that every follower is reachable
from the leader along directed edges (a spanning tree rooted at the leader),
equivalently that every eigenvalue of ``L + B`` has a positive real part.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from .binding import Precision, core_of


class GraphError(ValueError):
    """A graph that the control law cannot work with."""


class Graph:
    """Weighted directed follower graph with leader pinning gains.

    ``adjacency[i, j] = a_ij`` and ``pinning[i] = b_i``.  Followers are numbered
    from 0 here; the paper and the scenario files number them from 1 only in
    messages meant for people.
    """

    def __init__(self, adjacency, pinning):
        try:
            a = np.array(adjacency, dtype=float)
        except (TypeError, ValueError):
            raise GraphError("adjacency: expected an n x n matrix of numbers") from None
        if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] < 1:
            raise GraphError(f"adjacency: expected a square n x n matrix, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise GraphError("adjacency: every weight must be a finite number")
        if np.any(a < 0):
            i, j = np.argwhere(a < 0)[0]
            raise GraphError(f"adjacency[{i}][{j}] = {a[i, j]}: weights must be >= 0")
        if np.any(np.diag(a) != 0):
            i = int(np.argmax(np.diag(a) != 0))
            raise GraphError(f"adjacency[{i}][{i}] = {a[i, i]}: the graph is simple, no self-loops")
        rows, cols = np.nonzero(a)  # row-major: ascending j within each row
        self._setup(a.shape[0], rows, cols, a[rows, cols], pinning)

    @classmethod
    def from_edges(cls, n: int, rows, cols, weights, pinning) -> Graph:
        """The graph of ``a_ij = w`` for each ``(i, j, w)`` of ``zip(rows, cols, weights)``
        (followers from 0), without an n x n matrix: the form for large graphs."""
        rows, cols = np.asarray(rows, dtype=np.int64).reshape(-1), np.asarray(cols, dtype=np.int64).reshape(-1)
        w = np.asarray(weights, dtype=float).reshape(-1)
        if not rows.shape == cols.shape == w.shape:
            raise GraphError(f"edges: {rows.size} rows, {cols.size} columns and {w.size} weights")
        if n < 1 or np.any((rows < 0) | (rows >= n) | (cols < 0) | (cols >= n)):
            raise GraphError(f"edges: every follower must be in 0..{n - 1}")
        if not np.all(np.isfinite(w) & (w > 0)):
            raise GraphError("edges: every weight must be a finite number > 0")
        if np.any(rows == cols):
            i = int(rows[np.argmax(rows == cols)])
            raise GraphError(f"edge {i} -> {i}: the graph is simple, no self-loops")
        order = np.lexsort((cols, rows))
        rows, cols, w = rows[order], cols[order], w[order]
        twice = (rows[1:] == rows[:-1]) & (cols[1:] == cols[:-1])
        if np.any(twice):
            k = int(np.argmax(twice))
            raise GraphError(f"edge {rows[k]} <- {cols[k]} given twice")
        graph = cls.__new__(cls)
        graph._setup(int(n), rows, cols, w, pinning)
        return graph

    def _setup(self, n: int, rows: np.ndarray, cols: np.ndarray, w: np.ndarray, pinning) -> None:
        """Store the graph as CSR arrays (rows sorted, ascending j within a row) and check
        its pinning and reachability."""
        try:
            b = np.array(pinning, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise GraphError("pinning: expected n numbers") from None
        if b.shape != (n,):
            raise GraphError(f"pinning: expected {n} gains (one per follower), got {b.size}")
        if not np.all(np.isfinite(b)):
            raise GraphError("pinning: every gain must be a finite number")
        if np.any(b < 0):
            i = int(np.argmax(b < 0))
            raise GraphError(f"pinning[{i}] = {b[i]}: gains must be >= 0")
        self._n = n
        self.pinning = b
        self.indptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(rows, minlength=n), out=self.indptr[1:])
        self.indices = np.ascontiguousarray(cols, dtype=np.int64)
        self.weights = np.ascontiguousarray(w, dtype=np.float64)
        self._rows = np.ascontiguousarray(rows, dtype=np.int64)  # i of each stored a_ij
        for arr in (b, self.indptr, self.indices, self.weights):
            arr.setflags(write=False)
        ptr = self.indptr
        self._in = tuple(tuple(int(j) for j in self.indices[ptr[i] : ptr[i + 1]]) for i in range(n))
        by_col = np.argsort(cols, kind="stable")  # listeners of j, ascending i
        cptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(cols, minlength=n), out=cptr[1:])
        self._out = tuple(tuple(int(i) for i in rows[by_col[cptr[j] : cptr[j + 1]]]) for j in range(n))
        self._dense = None
        self._row_w: dict[int, dict[int, float]] = {}
        self._rounded: dict[str, tuple[np.ndarray, np.ndarray]] = {"double": (self.pinning, self.weights)}
        unreachable = self.unreachable()
        if unreachable:
            names = ", ".join(str(i + 1) for i in unreachable)
            raise GraphError(
                f"followers {names} (numbered from 1) cannot be reached from the leader: "
                "every follower needs a directed path from the leader (b_i > 0 somewhere "
                "upstream of it) for tracking"
            )

    @property
    def n(self) -> int:
        return self._n

    @property
    def edges(self) -> int:
        """How many ``a_ij > 0``."""
        return int(self.indices.size)

    @property
    def adjacency(self) -> np.ndarray:
        """``A`` as a dense n x n matrix, built on first use (O(n^2) memory: for small graphs
        and inspection; the control law uses the CSR arrays)."""
        if self._dense is None:
            a = np.zeros((self.n, self.n))
            a[self._rows, self.indices] = self.weights
            a.setflags(write=False)
            self._dense = a
        return self._dense

    @property
    def laplacian(self) -> np.ndarray:
        """``L`` (dense): l_ii = sum_j a_ij, l_ij = -a_ij (Section 2.1)."""
        a = self.adjacency
        return np.diag(a.sum(axis=1)) - a

    @property
    def lb(self) -> np.ndarray:
        """``L + B`` (dense)."""
        return self.laplacian + np.diag(self.pinning)

    def weight(self, i: int, j: int) -> float:
        """``a_ij`` (0 when j is not an in-neighbour of i)."""
        return self.row(i).get(j, 0.0)

    def row(self, i: int) -> dict[int, float]:
        """Row i's weights ``{j: a_ij}``, built on first use and kept (the stale policy asks
        for them every tick while an input is stale)."""
        got = self._row_w.get(i)
        if got is None:
            lo, hi = self.indptr[i], self.indptr[i + 1]
            got = self._row_w[i] = dict(zip(self._in[i], self.weights[lo:hi].tolist()))
        return got

    def in_neighbours(self, i: int) -> tuple[int, ...]:
        """Followers j with ``a_ij > 0``: the agents whose data follower i needs."""
        return self._in[i]

    def out_neighbours(self, j: int) -> tuple[int, ...]:
        """Followers i with ``a_ij > 0``: those who listen to follower j."""
        return self._out[j]

    def pinned(self, i: int) -> bool:
        """Whether follower i receives the leader's state (``b_i > 0``)."""
        return bool(self.pinning[i] > 0)

    @property
    def degree(self) -> np.ndarray:
        """Each follower's row total ``sum_j a_ij + b_i``: the gain of its own value in its
        brackets (the implicit leader-velocity step divides by it)."""
        return np.bincount(self._rows, weights=self.weights, minlength=self.n) + self.pinning

    def unreachable(self) -> list[int]:
        """Followers with no directed path from the leader, by breadth-first search.

        Information flows from j to i when ``a_ij > 0`` and from the leader to i
        when ``b_i > 0``.
        """
        seen = [bool(x > 0) for x in self.pinning]
        queue = deque(i for i in range(self.n) if seen[i])
        while queue:
            j = queue.popleft()
            for i in self.out_neighbours(j):
                if not seen[i]:
                    seen[i] = True
                    queue.append(i)
        return [i for i in range(self.n) if not seen[i]]

    def gains(self, build: Precision) -> tuple[np.ndarray, np.ndarray]:
        """``(pinning, weights)`` rounded to the real of ``build`` (read-only, made once)."""
        got = self._rounded.get(build.name)
        if got is None:
            got = self._rounded[build.name] = (self.pinning.astype(build.dtype), self.weights.astype(build.dtype))
            for arr in got:
                arr.setflags(write=False)
        return got

    def disagreement(self, z: np.ndarray, z0, precision: str = "double") -> np.ndarray:
        """``sum_j a_ij (z_i - z_j) + b_i (z_i - z0)`` for every follower at once.

        Equals ``sum_j l_ij z_j + b_i (z_i - z0)``, the bracket of eqs. (7), (9), (29)
        and (31).  ``z`` is (n, m), ``z0`` is (m,).  The sum runs over each
        row's in-neighbours in ascending order, the same floating-point operations as
        :meth:`row_disagreement` and :class:`RowBrackets`, so a controller alone in its
        process computes bit-for-bit what the batch computes (a matrix product would not).
        ``precision`` is the build of the core it runs on (``controller.precision``): with
        ``float`` the values and the gains are rounded to float32 and so is the result.
        """
        build = core_of(precision)
        z = np.ascontiguousarray(z, dtype=build.dtype)
        z0 = np.ascontiguousarray(z0, dtype=build.dtype)
        if z.ndim != 2 or z.shape[0] != self.n or z0.shape != z.shape[1:]:
            raise GraphError(
                f"disagreement: expected ({self.n}, m) values and (m,) leader values, "
                f"got shapes {z.shape} and {z0.shape}"
            )
        out = np.empty_like(z)
        pinning, weights = self.gains(build)
        build.core.disagreement(z, z0, pinning, self.indptr, self.indices, weights, out)  # (7), (9)
        return out

    def row_disagreement(
        self,
        i: int,
        z_i,
        neighbours: dict[int, np.ndarray],
        z0=None,
        weights: dict[int, float] | None = None,
        pin: float | None = None,
    ) -> np.ndarray:
        """The same bracket for follower i alone, from the data it receives.

        ``neighbours`` maps each in-neighbour j to its ``z_j``; ``z0`` is needed only
        when ``b_i > 0``.  This is what a controller running in its own process uses.
        ``weights`` and ``pin`` replace ``a_ij`` and ``b_i`` (see :meth:`row_weights`).
        """
        z_i = np.asarray(z_i, dtype=float)
        b = self.pinning[i] if pin is None else pin
        if self.pinning[i] > 0:
            if z0 is None:
                raise GraphError(f"follower {i + 1} is pinned to the leader but got no leader value")
            acc = b * (z_i - np.asarray(z0, dtype=float))
        else:
            acc = np.zeros_like(z_i)
        for j in self.in_neighbours(i):
            a = self.weight(i, j) if weights is None else weights[j]
            acc += a * (z_i - neighbours[j])
        return acc  # the batch's padded slots and zero pins add exact zeros: same values

    def row_brackets(self, i: int, m: int, precision: str = "double") -> RowBrackets:
        """Follower i's brackets as one step of the core with buffers of its own (see :class:`RowBrackets`)."""
        return RowBrackets(self, i, m, precision)

    def row_weights(
        self, i: int, fresh: dict[int, bool], leader_fresh: bool, policy: str = "drop"
    ) -> tuple[dict[int, float], float]:
        """Row i's weights ``({j: a_ij}, b_i)`` when some of its inputs are stale.

        ``hold``: the nominal weights (stale samples are used as they are).  ``drop``:
        a stale neighbour's ``a_ij`` (and, when the leader's sample is stale, ``b_i``)
        becomes 0 and the fresh ones are scaled by ``total / fresh total``, so that the
        row keeps its total weight ``d_i + b_i`` and with it the gains the protocol was
        tuned for.  When nothing in the row is fresh there is nothing to scale: the row
        holds (nominal weights on the last samples).  All fresh: the nominal weights,
        unscaled, exactly.
        """
        nbrs = self.in_neighbours(i)
        a = self.row(i)
        b = float(self.pinning[i])
        if policy == "hold" or (all(fresh[j] for j in nbrs) and (leader_fresh or b == 0.0)):
            return dict(a), b
        if policy != "drop":
            raise ValueError(f"stale policy: expected 'drop' or 'hold', got {policy!r}")
        total = sum(a.values()) + b
        kept = sum(a[j] for j in nbrs if fresh[j]) + (b if leader_fresh else 0.0)
        if kept == 0.0:
            return dict(a), b
        scale = total / kept
        return ({j: a[j] * scale if fresh[j] else 0.0 for j in nbrs}, b * scale if leader_fresh else 0.0)


class RowBrackets:
    """Follower i's brackets, computed alone from the samples it receives (a controller
    process's hot path): the values of :meth:`Graph.row_disagreement`, bit for bit, in one
    call of the C core instead of three numpy passes.

    The caller writes the samples into the buffers, row r for the r-th in-neighbour of
    ``nbrs``: ``nx``, ``nv``, ``nw`` (the neighbours' states and estimates), ``x0``, ``v0``
    (the leader's, when pinned), and the weights into ``wx``, ``ww`` and ``pin`` (the
    nominal ones until :meth:`set_weights` says otherwise); then calls it.  The results
    are ``ex``, ``evc`` and ``ew``, each ``(1, m)``, overwritten by every call.  Every
    buffer has the dtype of the build ``precision`` (``controller.precision``): a sample
    written into it is rounded to float32 there with ``float``, as are the own state and
    estimate the call is given.
    """

    def __init__(self, graph: Graph, i: int, m: int, precision: str = "double"):
        build = core_of(precision)
        self.core, dt = build.core, build.dtype
        self.nbrs = graph.in_neighbours(i)
        d = len(self.nbrs)
        self.nx, self.nv, self.nw = np.zeros((d, m), dt), np.zeros((d, m), dt), np.zeros((d, m), dt)
        self.x0, self.v0 = np.zeros(m, dt), np.zeros(m, dt)
        self.x, self.v, self.w = np.zeros(m, dt), np.zeros(m, dt), np.zeros(m, dt)  # the own values, rounded
        self._nominal_w = np.array(graph.weights[graph.indptr[i] : graph.indptr[i + 1]], dtype=np.float64)
        self._nominal_pin = float(graph.pinning[i])
        self.wx, self.ww, self.pin = np.empty(d, dt), np.empty(d, dt), np.empty(2, dt)
        self.set_nominal()
        self.pinned = bool(graph.pinning[i] > 0)
        self.ex, self.evc, self.ew = np.zeros((1, m), dt), np.zeros((1, m), dt), np.zeros((1, m), dt)

    def set_nominal(self) -> None:
        """The nominal weights ``a_ij`` and ``b_i``, for the states and the estimate."""
        self.wx[:], self.ww[:], self.pin[:] = self._nominal_w, self._nominal_w, self._nominal_pin

    def set_weights(self, wx: dict[int, float], bx: float, ww: dict[int, float] | None, bw: float) -> None:
        """The weights of :meth:`Graph.row_weights` (``ww=None``: the estimate's are unchanged)."""
        for r, j in enumerate(self.nbrs):
            self.wx[r] = wx[j]
        self.pin[0] = bx
        if ww is not None:
            for r, j in enumerate(self.nbrs):
                self.ww[r] = ww[j]
            self.pin[1] = bw

    def __call__(self, x: np.ndarray, v: np.ndarray, w: np.ndarray | None) -> None:
        """Brackets of ``x``, ``v`` and (unless ``w`` is None) the estimate ``w``, each ``(m,)``."""
        estimated = w is not None
        if x.dtype != self.x.dtype:  # the float build: the own values rounded, into buffers of their own
            self.x[:], self.v[:] = x, v
            x, v = self.x, self.v
            if estimated:
                self.w[:] = w
                w = self.w
        self.core.row_brackets(
            x,
            v,
            w if estimated else self.x0,
            self.nx,
            self.nv,
            self.nw,
            self.x0,
            self.v0,
            self.wx,
            self.ww,
            self.pin,
            self.pinned,
            estimated,
            self.ex,
            self.evc,
            self.ew,
        )
