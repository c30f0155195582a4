"""Exact critic values along one action: a tree ensemble's step function on its own grid.

With the state and every other action fixed, an XGBoost critic is a step function of action j
whose steps sit at the ensemble's split thresholds on j. :class:`CriticLines` reads the trees
once and, for N episodes at a time, walks every tree with the fixed features resolved and both
branches followed at splits on action j (and at splits on its integrator that separate the
held and the unheld value). Each tree then contributes one value per interval of the grid;
summing the intervals in a difference array gives Q̂ at every cell of the line at the cost of
the cells the trees actually separate, not one prediction per cell.

The grid along action j (:class:`ActionLattice`) has the bound ``low_j`` (where the integrator
is held), the cells between consecutive thresholds inside the box, and the bound ``high_j``.
The values are sums of the stored float32 leaves in float64: equal to the booster's prediction
up to float32 rounding and a constant (the base score), so callers use them to rank cells and
re-score their choice with the critic itself.
"""

from __future__ import annotations

import json
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["ActionLattice", "CriticLines", "Forest", "read_forest", "float32_cell_range"]


def float32_cell_range(edges: np.ndarray, cell: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The float64 values that a float32 comparison puts in cell ``cell`` of sorted ``edges``.

    Cell c holds x with ``edges[c−1] <= float32(x) < edges[c]`` (c = 0 … len(edges); the end
    cells are unbounded), so with round-to-nearest it reaches half a float32 step beyond the
    float32 values on either side. Returns inclusive float64 (lower, upper) bounds, the
    rounding midpoints themselves excluded (−inf/+inf for the end cells).
    """
    edges = np.asarray(edges, dtype=np.float32)
    c = np.asarray(cell, dtype=np.int64)
    k = len(edges)
    lower = np.full(c.shape, -np.inf)
    upper = np.full(c.shape, np.inf)
    if k == 0:
        return lower, upper
    first = edges[np.clip(c - 1, 0, k - 1)]  # smallest float32 value of the cell
    below = np.nextafter(first, np.float32(-np.inf)).astype(np.float64)
    mid_low = np.nextafter((below + first.astype(np.float64)) / 2, np.inf)
    lower = np.where(c > 0, mid_low, lower)
    end = edges[np.clip(c, 0, k - 1)]  # first float32 value of the next cell
    last = np.nextafter(end, np.float32(-np.inf)).astype(np.float64)
    mid_high = np.nextafter((last + end.astype(np.float64)) / 2, -np.inf)
    upper = np.where(c < k, mid_high, upper)
    return lower, upper


class ActionLattice:
    """The critic's cells along each action, with the two bounds as cells of their own.

    Index 0 is ``low_j`` itself, indices 1 … K_j the intervals between consecutive float32
    thresholds strictly inside the box (the first starts just above ``low_j``, the last ends
    just below ``high_j``), index K_j + 1 is ``high_j``.

    Args:
        low, high: (d,) action bounds.
        knots: Per-action split thresholds (any values; those outside the box are ignored).
    """

    def __init__(self, low: np.ndarray, high: np.ndarray, knots: Sequence[np.ndarray]) -> None:
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)
        self.lower: list[np.ndarray] = []
        self.upper: list[np.ndarray] = []
        self._inner: list[np.ndarray] = []
        for j, values in enumerate(knots):
            lo32, hi32 = np.float32(self.low[j]), np.float32(self.high[j])
            edges = np.unique(np.asarray(values, dtype=np.float32))
            inner = edges[(edges > lo32) & (edges < hi32)]
            self._inner.append(inner)
            # interior cell k (1-based) is float32 cell k − 1 of the inner edges, strictly
            # inside the box (a bound itself holds the integrator); high_j closes the last
            # cell, so none of its float32 values reaches high_j
            cells = np.arange(len(inner) + 1)
            starts, ends = float32_cell_range(np.append(inner, hi32), cells)
            starts = np.maximum(starts, np.nextafter(self.low[j], np.inf))
            ends = np.minimum(ends, np.nextafter(self.high[j], -np.inf))
            self.lower.append(np.concatenate([[self.low[j]], starts, [self.high[j]]]))
            self.upper.append(np.concatenate([[self.low[j]], ends, [self.high[j]]]))

    @property
    def sizes(self) -> tuple[int, ...]:
        """Number of lattice indices along each action (cells plus the two bounds)."""
        return tuple(len(x) for x in self.lower)

    def index(self, actions: np.ndarray) -> np.ndarray:
        """Lattice index of each action (shape (..., d)), as the critic sees it.

        (An action within half a float32 step below ``high_j`` is counted in the last cell
        although the critic sees ``high_j``; only a threshold exactly at ``high_j`` tells them
        apart, and the solver re-scores its choices with the critic.)
        """
        a = np.asarray(actions, dtype=np.float64)
        out = np.empty(a.shape, dtype=np.int64)
        for j, inner in enumerate(self._inner):
            cell = 1 + np.searchsorted(inner, a[..., j].astype(np.float32), side="right")
            top = len(self.lower[j]) - 1
            out[..., j] = np.where(
                a[..., j] <= self.low[j], 0, np.where(a[..., j] >= self.high[j], top, cell)
            )
        return out

    def split_position(self, axis: int, threshold: np.ndarray) -> np.ndarray:
        """For thresholds t on action ``axis``: how many lattice indices satisfy x < t.

        The indices below t form a prefix of the lattice (its values increase), so a split at
        t sends indices [0, position) left and [position, K + 2) right.
        """
        t = np.asarray(threshold, dtype=np.float32)
        lo32, hi32 = np.float32(self.low[axis]), np.float32(self.high[axis])
        inner = self._inner[axis]
        # the bound low, the cells below t, the last cell (all its values are below high),
        # the bound high
        return (
            (lo32 < t).astype(np.int64)
            + np.searchsorted(inner, t, side="right")
            + (hi32 <= t).astype(np.int64)
            + (hi32 < t).astype(np.int64)
        )

    def points(self, axis: int, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The point of every cell along ``axis`` nearest each target value.

        Args:
            axis: The action.
            target: (n,) values to approach (a_{k−1}: the least move inside each cell).

        Returns:
            (n, K + 2) points and the (K + 2,) mask of non-empty cells.
        """
        lower, upper = self.lower[axis], self.upper[axis]
        points = np.clip(np.asarray(target, dtype=np.float64)[:, None], lower, upper)
        return points, lower <= upper


@dataclass(frozen=True)
class Forest:
    """A tree ensemble's nodes in global numbering (tree t's nodes follow tree t − 1's)."""

    roots: np.ndarray
    """(n_trees,) the root of each tree."""
    left: np.ndarray
    """(n_nodes,) left child, −1 at a leaf."""
    right: np.ndarray
    """(n_nodes,) right child, −1 at a leaf."""
    feature: np.ndarray
    """(n_nodes,) split feature (0 at a leaf)."""
    threshold: np.ndarray
    """(n_nodes,) float32 split threshold: x < threshold goes left; a leaf's value at a leaf."""


_FORESTS: weakref.WeakKeyDictionary[Any, Forest] = weakref.WeakKeyDictionary()


def read_forest(booster: Any) -> Forest:
    """The trees of a fitted ``xgboost.Booster`` (read from its JSON model once per booster).

    Raises:
        ValueError: Not a plain tree ensemble (no trees, or categorical splits).
    """
    cached = _FORESTS.get(booster)
    if cached is not None:
        return cached
    try:
        model = json.loads(booster.save_raw("json"))
        trees = model["learner"]["gradient_booster"]["model"]["trees"]
        left = [np.asarray(t["left_children"], dtype=np.int64) for t in trees]
        right = [np.asarray(t["right_children"], dtype=np.int64) for t in trees]
        feature = [np.asarray(t["split_indices"], dtype=np.int64) for t in trees]
        condition = [np.asarray(t["split_conditions"], dtype=np.float32) for t in trees]
    except (KeyError, TypeError, ValueError) as error:
        raise ValueError(f"not a tree ensemble: {error}") from error
    if not trees or any(t.get("categories_nodes") for t in trees):
        raise ValueError("not a tree ensemble of numeric splits")
    offsets = np.cumsum([0] + [len(x) for x in left])
    left_all = np.concatenate(
        [np.where(c >= 0, c + o, -1) for c, o in zip(left, offsets[:-1], strict=True)]
    )
    right_all = np.concatenate(
        [np.where(c >= 0, c + o, -1) for c, o in zip(right, offsets[:-1], strict=True)]
    )
    forest = Forest(
        roots=offsets[:-1].astype(np.int64),
        left=left_all,
        right=right_all,
        feature=np.where(left_all >= 0, np.concatenate(feature), 0),
        threshold=np.concatenate(condition),
    )
    try:
        _FORESTS[booster] = forest
    except TypeError:  # not weak-referenceable: read again next time
        pass
    return forest


class CriticLines:
    """Q̂ at every lattice cell along one action, for N episodes at once (see module doc).

    Args:
        forest: The critic's trees (:func:`read_forest`).
        n_features: The critic's number of feature columns.
        action_columns, integrator_columns: For each action (spec order), its feature column
            and the column of the integrator it owns (−1 where the critic has none).
        lattice: The cells along each action.

    Raises:
        ValueError: The trees split on a column the critic does not have, or the node table
            cannot pack the features.
    """

    def __init__(
        self,
        forest: Forest,
        n_features: int,
        action_columns: Sequence[int],
        integrator_columns: Sequence[int],
        lattice: ActionLattice,
    ) -> None:
        inner = forest.left >= 0
        if forest.feature.max(initial=0) >= n_features:
            raise ValueError("the trees use more features than the critic has")
        if n_features >= 256 or len(lattice.sizes) >= 255:
            raise ValueError("too many features or actions for the packed node table")
        self.roots = forest.roots
        self.lattice = lattice
        self.depth = _max_depth(forest.left, forest.right, forest.roots)
        self.integrator_columns = np.asarray(integrator_columns, dtype=np.int64)
        if np.any(forest.right[inner] != forest.left[inner] + 1):
            raise ValueError("a tree's right children do not follow its left children")
        # one 16-byte record per node, so that a visit touches one cache line: the left child
        # (−1 at a leaf; the right child follows it), feature | (action axis + 1) << 8 |
        # (integrator axis + 1) << 16, the lattice split position of an action split, and the
        # float32 threshold (a leaf's value at a leaf)
        tag = forest.feature.astype(np.int64)
        position = np.zeros(len(tag), dtype=np.int64)
        for axis, column in enumerate(action_columns):
            if column >= 0:
                at = inner & (forest.feature == column)
                tag[at] |= (axis + 1) << 8
                position[at] = lattice.split_position(axis, forest.threshold[at])
        for axis, column in enumerate(self.integrator_columns):
            if column >= 0:
                tag[inner & (forest.feature == column)] |= (axis + 1) << 16
        nodes = np.empty((len(tag), 4), dtype=np.int32)
        nodes[:, 0] = forest.left
        nodes[:, 1] = tag
        nodes[:, 2] = position
        nodes[:, 3] = forest.threshold.astype(np.float32).view(np.int32)
        self.nodes = nodes
        self._values = nodes.view(np.float32)  # the same memory: column 3 as float32

    def line(
        self, rows: np.ndarray, held: np.ndarray | None, unheld: np.ndarray, axis: int
    ) -> np.ndarray:
        """Sum of leaf values at every lattice cell of ``axis``, the other features as in ``rows``.

        Args:
            rows: (n, n_features) critic rows of the current actions (their own held flags).
            held, unheld: (n, d) the value of each action's integrator when held (on a bound)
                and when not; ``held`` None means never held.
            axis: The action that varies.

        Returns:
            (n, K_axis + 2) float64: Q̂ minus the base score, up to float32 rounding.
        """
        n = len(rows)
        size = self.lattice.sizes[axis]
        x = np.ascontiguousarray(rows, dtype=np.float32)
        has_integrator = bool(self.integrator_columns[axis] >= 0)
        unheld_value = np.zeros(n, dtype=np.float32)
        held_value = unheld_value
        if has_integrator:
            unheld_value = np.ascontiguousarray(unheld[:, axis], dtype=np.float32)
            held_value = (
                unheld_value if held is None else np.ascontiguousarray(held[:, axis], np.float32)
            )
        steps = _line_kernel(
            self.roots,
            self.nodes,
            self._values,
            x,
            held_value,
            unheld_value,
            has_integrator,
            axis,
            size,
            4 * (self.depth + 2),
        )
        return np.cumsum(steps, axis=1)[:, :size]


class _kernel:  # noqa: N801 - used as a decorator
    """``function`` compiled by numba at its first call (cached on disk when writable).

    Compiling lazily keeps numba out of imports that never walk trees (the CLI, the portfolio).
    """

    def __init__(self, function: Any) -> None:
        self.function = function
        self.compiled: Any = None

    def __call__(self, *args: Any) -> Any:
        if self.compiled is None:
            import numba

            self.compiled = numba.njit(cache=True, nogil=True)(self.function)
        return self.compiled(*args)


@_kernel
def _line_kernel(  # pragma: no cover - compiled; tested through CriticLines.line
    roots, nodes, values, x, held_value, unheld_value, has_integrator, axis, size, stack_size
):
    n = x.shape[0]
    steps = np.zeros((n, size + 1))
    stack_node = np.empty(stack_size, dtype=np.int64)
    stack_lo = np.empty(stack_size, dtype=np.int64)
    stack_hi = np.empty(stack_size, dtype=np.int64)
    action_tag = axis + 1
    for r in range(roots.shape[0]):  # tree-major: one tree stays in cache for all episodes
        for e in range(n):
            stack_node[0], stack_lo[0], stack_hi[0] = roots[r], 0, size - 1
            top = 1
            while top > 0:
                top -= 1
                node, lo, hi = stack_node[top], stack_lo[top], stack_hi[top]
                leaf = True
                while nodes[node, 0] >= 0:
                    left, tag = nodes[node, 0], nodes[node, 1]
                    t = values[node, 3]
                    if (tag >> 8) & 255 == action_tag:
                        p = nodes[node, 2]
                        if hi >= p:  # the right part waits on the stack
                            stack_node[top], stack_lo[top], stack_hi[top] = left + 1, max(lo, p), hi
                            top += 1
                        if lo >= p:  # no left part
                            leaf = False
                            break
                        node, hi = left, min(hi, p - 1)
                    elif has_integrator and (tag >> 16) & 255 == action_tag:
                        to_held = left if held_value[e] < t else left + 1
                        to_unheld = left if unheld_value[e] < t else left + 1
                        if to_held == to_unheld:
                            node = to_held
                            continue
                        if hi == size - 1 and lo < size - 1:  # the upper bound: held
                            stack_node[top], stack_lo[top], stack_hi[top] = to_held, hi, hi
                            top += 1
                            hi = size - 2
                        if lo == 0 and hi > 0:  # the lower bound: held
                            stack_node[top], stack_lo[top], stack_hi[top] = to_held, 0, 0
                            top += 1
                            lo = 1
                        node = to_held if (lo == 0 or lo == size - 1) else to_unheld
                    else:
                        node = left if x[e, tag & 255] < t else left + 1
                if leaf:
                    steps[e, lo] += values[node, 3]
                    steps[e, hi + 1] -= values[node, 3]
    return steps


def _max_depth(left: np.ndarray, right: np.ndarray, roots: np.ndarray) -> int:
    """Deepest leaf's depth over all trees (a root has depth 0), in global node numbers."""
    depth, level = 0, roots[left[roots] >= 0]
    while len(level):
        depth += 1
        children = np.concatenate([left[level], right[level]])
        level = children[left[children] >= 0]
    return depth
