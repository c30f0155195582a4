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

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from hoflon_cli.control.tree_kernels import full_line_kernel

if TYPE_CHECKING:
    from hoflon_cli.control.trees import CriticTrees, EnsembleTrees

__all__ = ["ActionLattice", "CriticLines", "EnsembleLines", "critic_lines", "float32_cell_range"]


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

    def index_along(self, actions: np.ndarray, axis: int) -> np.ndarray:
        """Lattice index along ``axis`` of each action (shape (..., d)): ``index(...)[..., axis]``."""
        a = np.asarray(actions, dtype=np.float64)[..., axis]
        cell = 1 + np.searchsorted(self._inner[axis], a.astype(np.float32), side="right")
        top = len(self.lower[axis]) - 1
        return np.where(a <= self.low[axis], 0, np.where(a >= self.high[axis], top, cell))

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

    def edges(self, axis: int) -> tuple[np.ndarray, np.float32, np.float32]:
        """The float32 thresholds strictly inside the box along ``axis``, and its bounds."""
        return self._inner[axis], np.float32(self.low[axis]), np.float32(self.high[axis])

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


class CriticLines:
    """Q̂ at every lattice cell along one action over the full trees (the ``xgboost`` backend).

    The ``compiled`` backend walks the same way over trees reduced once per decision
    (:meth:`hoflon_cli.control.trees.ReducedTrees.line`), with bit-identical sums.

    Args:
        trees: The critic's packed trees, with their lattice.
    """

    def __init__(self, trees: CriticTrees) -> None:
        if trees.lattice is None:
            raise ValueError("CriticLines needs trees tagged with a lattice")
        self.trees = trees
        self.lattice: ActionLattice = trees.lattice
        self.integrator_columns = trees.integrator_columns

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
        trees = self.trees
        inner, low, high = self.lattice.edges(axis)
        steps = full_line_kernel(
            trees.forest,
            trees.thr,
            trees.kind,
            trees.roots,
            x,
            held_value,
            unheld_value,
            has_integrator,
            axis,
            inner,
            low,
            high,
        )
        return np.cumsum(steps, axis=1)[:, :size]


class EnsembleLines:
    """:class:`CriticLines` of every member of a critic ensemble, valued μ − κσ.

    Args:
        trees: The ensemble's packed trees, with their (shared) lattice.
    """

    def __init__(self, trees: EnsembleTrees) -> None:
        self.members = [CriticLines(member) for member in trees.members]
        self.kappa = trees.kappa
        self.lattice: ActionLattice = self.members[0].lattice

    def line(
        self, rows: np.ndarray, held: np.ndarray | None, unheld: np.ndarray, axis: int
    ) -> np.ndarray:
        """μ − κσ at every lattice cell of ``axis`` (:meth:`CriticLines.line`'s arguments)."""
        from hoflon_cli.learn.ensemble import lower_bound

        values = [
            member.line(rows, held, unheld, axis) + np.float64(member.trees.base_score)
            for member in self.members
        ]
        return lower_bound(np.stack(values, axis=-1), self.kappa)


def critic_lines(trees: CriticTrees | EnsembleTrees) -> CriticLines | EnsembleLines:
    """The line walks of a critic's trees (one critic or an ensemble)."""
    if hasattr(trees, "members"):
        return EnsembleLines(trees)  # type: ignore[arg-type]
    return CriticLines(trees)  # type: ignore[arg-type]
