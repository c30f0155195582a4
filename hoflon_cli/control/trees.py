"""The critic's trees as the decision reads them: full-row predictions and per-decision reduced trees.

Candidates of one decision share their state: the observations, errors and integrators are
fixed, only the actions vary, and each integrator takes one of two values (held when its action
sits on a bound, unheld otherwise; docs/method.md §6). :class:`CriticTrees` packs the critic's
:class:`~hoflon_cli.learn.forest.Forest` into 8 bytes a node and records which feature is an
action or an integrator, once per objective. :meth:`CriticTrees.reduce` then resolves, for N
episodes at once, every split on a state feature (and every integrator split that sends the
held and the unheld value the same way); what is left of each tree splits only on actions and
on "action j is on a bound" (:class:`ReducedTrees`): a paper-machine tree of depth 12 keeps
about 40 of its ≈ 1 900 nodes.

Scoring a candidate on the reduced trees reaches the leaf XGBoost's walk over the full row
reaches, and the leaves are added in float32 onto the base score in tree order, as XGBoost
does: the values are bit-identical to ``booster.inplace_predict`` on the candidates' rows. The
exact line searches (:meth:`ReducedTrees.line`) walk the reduced trees with the same stack
discipline as :class:`~hoflon_cli.control.lines.CriticLines` on the full trees, so their sums
are bit-identical too.

Everything is elementwise over episodes: an episode's reduced trees depend on its own state
only, whatever batch it is reduced in. The kernels are in :mod:`hoflon_cli.control.tree_kernels`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from hoflon_cli.control import tree_kernels as kernels
from hoflon_cli.learn.forest import Forest

if TYPE_CHECKING:
    from hoflon_cli.control.features import FeatureLayout
    from hoflon_cli.control.lines import ActionLattice
    from hoflon_cli.plants.base import PlantSpec

__all__ = [
    "CriticTrees",
    "ReducedTrees",
    "EnsembleTrees",
    "EnsembleReduced",
    "critic_trees",
    "critic_action_knots",
    "critic_members",
]

_MAX_DEPTH = 100
"""Deepest tree the walks take (their stacks have 256 entries)."""


class CriticTrees:
    """A critic's forest packed for the decision, with the role of every feature.

    Args:
        forest: The critic's trees (:func:`hoflon_cli.learn.forest.read_forest`).
        n_features: The critic's number of feature columns.
        action_columns, integrator_columns: For each action (spec order), its feature column
            and the column of the integrator it holds (−1 where the critic has none).
        lattice: The cells along each action (for line searches), or None.

    Raises:
        ValueError: A tree layout the packed table cannot hold (more than 256 features,
            trees deeper than 100 or too large), or splits on a column the critic lacks.

    Attributes:
        forest: (n_nodes, 2) int32 node records (:mod:`~hoflon_cli.control.tree_kernels`).
        thr: ``forest`` viewed as float32 (column 1: thresholds and leaf values).
        kind: (256,) what each feature is: 0 a state, 1 + j action j, 64 + j its integrator.
    """

    def __init__(
        self,
        forest: Forest,
        n_features: int,
        action_columns: Sequence[int],
        integrator_columns: Sequence[int],
        lattice: ActionLattice | None = None,
    ) -> None:
        leaf = forest.is_leaf
        feature = forest.feature.astype(np.int64)
        if feature.max(initial=0) >= n_features or forest.n_features > n_features:
            raise ValueError("the trees use more features than the critic has")
        if n_features > 256 or len(action_columns) >= kernels.INTEGRATOR:
            raise ValueError("too many features or actions for the packed node table")
        index = np.arange(len(leaf), dtype=np.int64)
        offset = np.where(leaf, 0, forest.right.astype(np.int64) - index)
        if np.any(~leaf & (forest.left != index + 1)) or offset.max(initial=0) >= 1 << 21:
            raise ValueError("the trees are not in pre-order or too large for the node table")
        self.depth = forest.depth
        if self.depth > _MAX_DEPTH:
            raise ValueError(f"trees deeper than {_MAX_DEPTH} levels")
        self.n_features = n_features
        self.n_actions = len(action_columns)
        self.roots = forest.roots
        self.base_score = forest.base_score
        self.lattice = lattice
        self.action_columns = np.asarray(action_columns, dtype=np.int64)
        self.integrator_columns = np.asarray(integrator_columns, dtype=np.int64)
        code = (
            (offset << kernels.OFFSET_SHIFT)
            | np.where(leaf, kernels.LEAF, 0)
            | np.where(forest.default_left & ~leaf, kernels.DEFAULT_LEFT, 0)
            | np.where(leaf, 0, feature)
        )
        # code and threshold side by side: a visit reads one 8-byte record
        self.forest = np.empty((len(leaf), 2), dtype=np.int32)
        self.forest[:, 0] = code
        self.forest[:, 1] = forest.threshold.view(np.int32)
        self.thr = self.forest.view(np.float32)  # the same memory: column 1 as float32
        self.kind = np.zeros(256, dtype=np.int64)
        for axis, column in enumerate(self.action_columns):
            if column >= 0:
                self.kind[column] = 1 + axis
        for axis, column in enumerate(self.integrator_columns):
            if column >= 0:
                self.kind[column] = kernels.INTEGRATOR + axis
        # every action split's lattice position (the line walks read it from the reduced node)
        self.position = np.zeros(len(leaf), dtype=np.int32)
        if lattice is not None:
            for axis, column in enumerate(self.action_columns):
                split = ~leaf & (feature == column) if column >= 0 else np.zeros_like(leaf)
                if split.any():
                    where = lattice.split_position(axis, forest.threshold[split])
                    if where.max() > kernels.POSITION_MASK:
                        raise ValueError("a lattice too large for the reduced node table")
                    self.position[split] = where
        self._room = 64 * len(self.roots)  # reduced nodes per episode to allocate (grows)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        del state["thr"]  # a view of ``forest``: rebuilt on unpickling, not sent twice
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.thr = self.forest.view(np.float32)

    def line_edges(self, axis: int) -> tuple[np.ndarray, np.float32, np.float32]:
        """The lattice along ``axis`` as the line walks read it: inner edges, low, high (float32)."""
        if self.lattice is None:
            raise ValueError("these trees have no lattice for line searches")
        return self.lattice.edges(axis)

    def predict(self, rows: np.ndarray) -> np.ndarray:
        """float32 predictions of full critic rows (n, n_features): XGBoost's, bit for bit."""
        x = np.ascontiguousarray(rows, dtype=np.float32)
        out = np.empty(len(x), dtype=np.float32)
        kernels.predict_kernel(self.forest, self.thr, self.roots, self.base_score, x, out)
        return out

    def integrator_values(
        self, rows: np.ndarray, held: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each action's integrator when unheld and when held, float32 (n, d).

        Args:
            rows: (n, n_features) state rows (unheld integrators).
            held: (n, d) held value of each action's integrator (None: never held, the
                unheld value is used).
        """
        n, d = len(rows), self.n_actions
        unheld = np.zeros((n, d), dtype=np.float32)
        for axis, column in enumerate(self.integrator_columns):
            if column >= 0:
                unheld[:, axis] = rows[:, column]
        if held is None:
            return unheld, unheld
        held32 = np.where(self.integrator_columns >= 0, held, 0.0).astype(np.float32)
        return unheld, held32

    def reduce(self, rows: np.ndarray, held: np.ndarray | None) -> ReducedTrees:
        """The trees of N episodes reduced to their action and bound splits.

        Args:
            rows: (n, n_features) each episode's state row: observations, errors, unheld
                integrators (action columns are ignored).
            held: (n, d) held value of each action's integrator, or None (never held).
        """
        x = np.ascontiguousarray(rows, dtype=np.float32)
        unheld, held32 = self.integrator_values(rows, held)
        n, n_trees = len(x), len(self.roots)
        roots = np.empty((n, n_trees), dtype=np.int32)
        depth = np.empty((n, n_trees), dtype=np.int32)
        while True:  # the table's size only decides whether it fits, never what it holds
            room = max(1, n) * self._room
            nodes = np.empty((room, 4), dtype=np.int32)
            values = np.empty(room, dtype=np.float32)
            count = kernels.reduce_kernel(
                self.forest,
                self.thr,
                self.kind,
                self.position,
                self.roots,
                x,
                held32,
                unheld,
                self.n_actions,
                nodes,
                values,
                roots,
                depth,
            )
            if count >= 0:
                break
            self._room *= 2
        sizes = None if self.lattice is None else self.lattice.sizes
        return ReducedTrees(
            nodes[:count], values[:count], roots, depth, self.base_score, self.n_actions, sizes
        )


class ReducedTrees:
    """Per-episode trees that split only on actions and on "action j sits on a bound".

    The node table is described in :mod:`hoflon_cli.control.tree_kernels`; ``roots[e, t]``
    is tree t of episode e and ``depth[e, t]`` its deepest leaf.
    """

    def __init__(
        self,
        nodes: np.ndarray,
        values: np.ndarray,
        roots: np.ndarray,
        depth: np.ndarray,
        base_score: np.float32,
        n_actions: int,
        lattice_sizes: tuple[int, ...] | None = None,
    ) -> None:
        self.nodes = nodes
        self.values = values
        self.roots = roots
        self.depth = depth
        self.base_score = base_score
        self.n_actions = n_actions
        self.lattice_sizes = lattice_sizes
        """Lattice indices along each action of the lattice whose split positions the nodes
        carry (None: trees reduced without one, which have no line searches)."""

    @property
    def n(self) -> int:
        """Number of episodes."""
        return len(self.roots)

    def take(self, episodes: Any) -> ReducedTrees:
        """The trees of some episodes (sharing the node table)."""
        return ReducedTrees(
            self.nodes,
            self.values,
            self.roots[episodes],
            self.depth[episodes],
            self.base_score,
            self.n_actions,
            self.lattice_sizes,
        )

    def score(self, candidates: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray | None:
        """Q̂ of candidates (n, m, d) of each episode, float32 (n, m), equal to XGBoost's.

        A candidate's integrator j is held when its action j is on (or beyond) a bound, as
        :meth:`~hoflon_cli.control.features.FeatureLayout.with_actions` builds the rows.

        Returns:
            The values, or None when a candidate has a missing (NaN) action: the fixed-length
            walks do not follow default children, so the caller predicts full rows instead.
        """
        candidates = np.asarray(candidates, dtype=np.float64)
        n, m, d = candidates.shape
        features = np.empty((n, m, 2 * d), dtype=np.float32)
        features[:, :, :d] = candidates
        np.logical_or(candidates <= low, candidates >= high, out=features[:, :, d:])
        if np.isnan(features[:, :, :d]).any():
            return None
        out = np.empty((n, m), dtype=np.float32)
        kernels.score_kernel(
            self.nodes, self.values, self.roots, self.depth, self.base_score, features, out
        )
        return out

    def line(
        self,
        actions: np.ndarray,
        axis: int,
        edges: tuple[np.ndarray, np.float32, np.float32],
        low: np.ndarray,
        high: np.ndarray,
    ) -> np.ndarray:
        """Sum of leaf values at every lattice cell along ``axis``, the other actions fixed.

        The same walk as :meth:`~hoflon_cli.control.lines.CriticLines.line` (and the same
        float64 sums) on the reduced trees.

        Args:
            actions: (n, d) the current actions.
            axis: The action that varies.
            edges: The lattice along ``axis`` (:meth:`CriticTrees.line_edges`): the lattice of
                the trees these were reduced from, whose split positions the nodes carry.
            low, high: (d,) action bounds.

        Returns:
            (n, K_axis + 2) float64: Q̂ minus the base score, up to float32 rounding.
        """
        size = len(edges[0]) + 3  # the bound low, the cells between the edges, the bound high
        if self.lattice_sizes is None or self.lattice_sizes[axis] != size:
            raise ValueError("line searches need the lattice these trees were reduced with")
        actions = np.asarray(actions, dtype=np.float64)
        on_bound = np.ascontiguousarray((actions <= low) | (actions >= high))
        steps = kernels.reduced_line_kernel(
            self.nodes,
            self.values,
            self.roots,
            np.ascontiguousarray(actions, dtype=np.float32),
            on_bound,
            axis,
            size,
        )
        return np.cumsum(steps, axis=1)[:, :size]


class EnsembleTrees:
    """The trees of every member of a critic ensemble on one lattice, valued μ − κσ.

    Each member is packed and reduced on its own (:class:`CriticTrees`), so each member's
    values are its XGBoost predictions bit for bit; they are combined in float64 by
    :func:`~hoflon_cli.learn.ensemble.lower_bound`.

    Args:
        members: Each member's packed trees (tagged with the same lattice, or none).
        kappa: Weight κ of the members' spread.
    """

    def __init__(self, members: Sequence[CriticTrees], kappa: float) -> None:
        if len(members) < 2:
            raise ValueError("an ensemble of trees needs two members or more")
        self.members = tuple(members)
        self.kappa = float(kappa)
        self.lattice = self.members[0].lattice
        self.n_actions = self.members[0].n_actions
        self.integrator_columns = self.members[0].integrator_columns

    def line_edges(self, axis: int) -> tuple[np.ndarray, np.float32, np.float32]:
        """The shared lattice along ``axis`` (:meth:`CriticTrees.line_edges`)."""
        return self.members[0].line_edges(axis)

    def predict(self, rows: np.ndarray) -> np.ndarray:
        """μ − κσ of full critic rows (n, n_features), float64."""
        from hoflon_cli.learn.ensemble import lower_bound

        values = np.stack([m.predict(rows) for m in self.members], axis=-1)
        return lower_bound(values, self.kappa)

    def reduce(self, rows: np.ndarray, held: np.ndarray | None) -> EnsembleReduced:
        """Every member's trees reduced for N episodes (:meth:`CriticTrees.reduce`)."""
        return EnsembleReduced([m.reduce(rows, held) for m in self.members], self.kappa)


class EnsembleReduced:
    """Every member's :class:`ReducedTrees` for the same episodes, valued μ − κσ."""

    def __init__(self, members: Sequence[ReducedTrees], kappa: float) -> None:
        self.members = tuple(members)
        self.kappa = kappa
        self.lattice_sizes = self.members[0].lattice_sizes

    @property
    def n(self) -> int:
        """Number of episodes."""
        return self.members[0].n

    def take(self, episodes: Any) -> EnsembleReduced:
        """The trees of some episodes."""
        return EnsembleReduced([m.take(episodes) for m in self.members], self.kappa)

    def score(self, candidates: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray | None:
        """μ − κσ of candidates (n, m, d), float64 (n, m); None as :meth:`ReducedTrees.score`."""
        from hoflon_cli.learn.ensemble import lower_bound

        values = []
        for member in self.members:
            scored = member.score(candidates, low, high)
            if scored is None:
                return None
            values.append(scored)
        return lower_bound(np.stack(values, axis=-1), self.kappa)

    def line(
        self,
        actions: np.ndarray,
        axis: int,
        edges: tuple[np.ndarray, np.float32, np.float32],
        low: np.ndarray,
        high: np.ndarray,
    ) -> np.ndarray:
        """μ − κσ at every lattice cell along ``axis`` (:meth:`ReducedTrees.line` of each
        member plus its base score), (n, K_axis + 2) float64."""
        from hoflon_cli.learn.ensemble import lower_bound

        values = [
            member.line(actions, axis, edges, low, high) + np.float64(member.base_score)
            for member in self.members
        ]
        return lower_bound(np.stack(values, axis=-1), self.kappa)


def critic_members(critic: Any) -> tuple[Any, ...]:
    """The members of a critic ensemble (``critic.members``), or the critic itself alone."""
    members = getattr(critic, "members", None)
    return tuple(members) if members else (critic,)


def _critic_forest(critic: Any) -> Forest | None:
    """The trees of an XGBoost critic (``critic.forest`` when it carries its own, as a critic
    relative to the target does, else ``critic.booster_``'s), or None when it has none."""
    from hoflon_cli.learn.forest import Forest, read_forest

    own = getattr(critic, "forest", None)
    if isinstance(own, Forest):
        return own
    booster = getattr(critic, "booster_", None)
    if booster is None or not hasattr(booster, "save_raw"):
        return None
    try:
        return read_forest(booster)
    except ValueError:  # not a plain tree booster
        return None


def critic_trees(
    critic: Any,
    layout: FeatureLayout,
    spec: PlantSpec,
    lattice: ActionLattice | None = None,
    kappa: float = 0.0,
) -> CriticTrees | EnsembleTrees | None:
    """The tagged trees of an XGBoost critic, or None when it has none the walks can read.

    Args:
        critic: The critic (its trees are ``critic.booster_``), or an ensemble of such critics
            (``critic.members``: :class:`EnsembleTrees` valued μ − κσ; one member: its trees).
        layout: The critic's feature layout.
        spec: The plant spec.
        lattice: The cells along each action, for line searches (None: no lines).
        kappa: Weight κ of an ensemble's spread.
    """
    members = critic_members(critic)
    if len(members) > 1:
        trees = [_member_trees(m, layout, spec, lattice) for m in members]
        if any(t is None for t in trees):
            return None
        return EnsembleTrees(trees, kappa)  # type: ignore[arg-type]
    return _member_trees(members[0], layout, spec, lattice)


def _member_trees(
    critic: Any, layout: FeatureLayout, spec: PlantSpec, lattice: ActionLattice | None
) -> CriticTrees | None:
    forest = _critic_forest(critic)
    if forest is None:
        return None
    actions = dict(zip(layout.action_sources.tolist(), layout.action_columns.tolist(), strict=True))
    owners = dict(
        zip(layout.integrator_sources.tolist(), layout.integrator_columns.tolist(), strict=True)
    )
    d = spec.n_actions
    try:
        return CriticTrees(
            forest,
            layout.n_features,
            [actions.get(j, -1) for j in range(d)],
            [owners.get(j, -1) for j in range(d)],
            lattice,
        )
    except ValueError:  # a tree layout the walks do not handle: the critic's own predict
        return None


def critic_action_knots(critic: Any, spec: PlantSpec) -> list[np.ndarray] | None:
    """The split thresholds of each action in an XGBoost critic (None if it has no booster).

    Reads ``critic.booster_`` (a fitted ``xgboost.Booster``) through
    :func:`~hoflon_cli.learn.forest.read_forest`; the feature order is the critic's
    ``features`` (default ``spec.critic_features``). For an ensemble, the union of its
    members' thresholds (the cells on which every member, hence μ − κσ, is constant).
    """
    from hoflon_cli.control.features import model_features

    knots: list[list[np.ndarray]] = [[] for _ in spec.action_names]
    for member in critic_members(critic):
        forest = _critic_forest(member)
        if forest is None:
            return None
        features = list(model_features(member, spec.critic_features))
        inner = ~forest.is_leaf
        split = forest.threshold.astype(np.float64)
        for j, name in enumerate(spec.action_names):
            knots[j].append(split[inner & (forest.feature == features.index(name))])
    return [np.unique(np.concatenate(k)) for k in knots]
