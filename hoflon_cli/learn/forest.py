"""A compact array form of an XGBoost tree ensemble and a compiled predictor that equals XGBoost.

:func:`read_forest` reads a fitted ``xgboost.Booster`` once (cached per booster) into a
:class:`Forest`: one 16-byte record per node in global numbering (tree t's nodes follow tree
t − 1's), the root of every tree and the base score. It parses the booster's own binary model
(``save_raw("ubj")``, UBJSON with big-endian typed arrays read by ``numpy.frombuffer``), which
takes ≈ 0.2 s for a 2.3 M-node forest where the JSON text model takes ≈ 5 s.

:meth:`Forest.predict` walks the trees in numba-compiled code exactly as XGBoost 3.2's CPU
predictor does (``src/predictor/predict_fn.h``, ``cpu_predictor.cc``), so its float32 outputs
are bit-identical to ``booster.inplace_predict``:

- a row's features are rounded to float32 first;
- at a split, a missing value (NaN) goes to the node's default child, otherwise
  ``x < threshold`` goes left;
- the output starts at the base score and the trees' leaf values are added to it one tree
  after the other, in float32.

Only plain ensembles are read: one output, numeric splits, the ``gbtree`` booster, and an
objective without an output transform (the regression losses hoflon trains).

numba is imported when a kernel first runs (compiled then, and cached on disk when the package
folder is writable), so importing this module stays cheap.
"""

from __future__ import annotations

import struct
import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np

from hoflon_cli.jit import compiled

__all__ = [
    "Forest",
    "read_forest",
    "parse_ubjson",
    "predict_kernel",
    "LEAF",
    "DEFAULT_LEFT",
    "FEATURE_MASK",
]

LEAF = -1
"""The left child of a leaf."""
DEFAULT_LEFT = 1 << 30
"""Bit of a node's tag: a missing value goes left."""
FEATURE_MASK = (1 << 16) - 1
"""Bits of a node's tag holding its split feature."""

# objectives whose prediction is the raw margin (no sigmoid, exp, softmax)
_IDENTITY_OBJECTIVES = frozenset(
    {
        "reg:squarederror",
        "reg:linear",
        "reg:absoluteerror",
        "reg:pseudohubererror",
        "reg:quantileerror",
        "reg:squaredlogerror",
    }
)


@dataclass(frozen=True, eq=False)
class Forest:
    """A tree ensemble's nodes in global numbering, with the base score.

    ``nodes[i]`` is one record of four int32: the left child (:data:`LEAF` at a leaf), the
    right child, a tag (the split feature in the low 16 bits, :data:`DEFAULT_LEFT` when a
    missing value goes left) and the float32 bits of the split threshold, or of the leaf value
    at a leaf. One record per node keeps a visit on one cache line.
    """

    nodes: np.ndarray
    """(n_nodes, 4) int32 node records (class doc)."""
    roots: np.ndarray
    """(n_trees,) int64 root of each tree."""
    base_score: np.float32
    """What the trees' leaf values are added to (XGBoost's intercept)."""
    n_features: int
    """Number of input features of the booster."""

    @property
    def left(self) -> np.ndarray:
        """(n_nodes,) left child, :data:`LEAF` at a leaf."""
        return self.nodes[:, 0]

    @property
    def right(self) -> np.ndarray:
        """(n_nodes,) right child (:data:`LEAF` at a leaf)."""
        return self.nodes[:, 1]

    @property
    def feature(self) -> np.ndarray:
        """(n_nodes,) split feature (0 at a leaf)."""
        return self.nodes[:, 2] & FEATURE_MASK

    @property
    def default_left(self) -> np.ndarray:
        """(n_nodes,) whether a missing value goes left."""
        return (self.nodes[:, 2] & DEFAULT_LEFT) != 0

    @property
    def values(self) -> np.ndarray:
        """``nodes`` viewed as float32 (column 3: thresholds and leaf values)."""
        return self.nodes.view(np.float32)

    @property
    def threshold(self) -> np.ndarray:
        """(n_nodes,) float32 split threshold (``x < threshold`` goes left); the value at a leaf."""
        return self.nodes[:, 3].view(np.float32)

    @property
    def is_leaf(self) -> np.ndarray:
        """(n_nodes,) whether a node is a leaf."""
        return self.nodes[:, 0] == LEAF

    @property
    def depth(self) -> int:
        """Deepest leaf's depth over all trees (a root has depth 0)."""
        left, right = self.nodes[:, 0], self.nodes[:, 1]
        depth, level = 0, self.roots[left[self.roots] != LEAF]
        while len(level):
            depth += 1
            children = np.concatenate([left[level], right[level]])
            level = children[left[children] != LEAF]
        return depth

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Predictions for rows ``X`` (n, n_features): float32, equal to ``inplace_predict``.

        Trees are walked one after the other over all rows (each tree stays in cache while
        every row crosses it); NaN marks a missing value.
        """
        rows = np.ascontiguousarray(X, dtype=np.float32)
        if rows.ndim != 2 or rows.shape[1] != self.n_features:
            raise ValueError(f"expected rows of {self.n_features} features, got {rows.shape}")
        out = np.empty(len(rows), dtype=np.float32)
        predict_kernel(self.nodes, self.values, self.roots, self.base_score, rows, out)
        return out


_FORESTS: weakref.WeakKeyDictionary[Any, Forest] = weakref.WeakKeyDictionary()


def read_forest(booster: Any) -> Forest:
    """The trees of a fitted ``xgboost.Booster``, read from its binary model once per booster.

    Raises:
        ValueError: Not a plain tree ensemble of one output with numeric splits (module doc).
    """
    cached = _FORESTS.get(booster)
    if cached is not None:
        return cached
    try:
        learner = parse_ubjson(bytes(booster.save_raw("ubj")))["learner"]
        forest = _forest_from_model(learner)
    except (KeyError, TypeError, IndexError) as error:
        raise ValueError(f"not a tree ensemble: {error!r}") from error
    try:
        _FORESTS[booster] = forest
    except TypeError:  # not weak-referenceable: read again next time
        pass
    return forest


def _forest_from_model(learner: dict[str, Any]) -> Forest:
    """A :class:`Forest` from the ``learner`` object of an XGBoost model (JSON schema)."""
    params = learner["learner_model_param"]
    objective = learner.get("objective", {}).get("name", "reg:squarederror")
    if objective not in _IDENTITY_OBJECTIVES:
        raise ValueError(f"objective {objective} transforms the margin; not supported")
    if int(params.get("num_class", "0")) > 1 or int(params.get("num_target", "1")) > 1:
        raise ValueError("a booster with several outputs is not supported")
    booster = learner["gradient_booster"]
    if booster.get("name", "gbtree") != "gbtree":
        raise ValueError(f"booster {booster.get('name')} is not a plain tree ensemble")
    trees = booster["model"]["trees"]
    if not trees:
        raise ValueError("the booster has no trees")
    for tree in trees:
        if len(tree["categories_nodes"]) or np.any(np.asarray(tree["split_type"]) != 0):
            raise ValueError("categorical splits are not supported")
        if int(tree["tree_param"].get("size_leaf_vector", "1")) > 1:
            raise ValueError("vector leaves are not supported")
    sizes = np.array([len(t["left_children"]) for t in trees], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    starts = np.repeat(offsets[:-1], sizes)  # each node's tree offset
    left = np.concatenate([np.asarray(t["left_children"], dtype=np.int64) for t in trees])
    right = np.concatenate([np.asarray(t["right_children"], dtype=np.int64) for t in trees])
    feature = np.concatenate([np.asarray(t["split_indices"], dtype=np.int64) for t in trees])
    default = np.concatenate([np.asarray(t["default_left"], dtype=np.int64) for t in trees])
    value = np.concatenate([np.asarray(t["split_conditions"], dtype=np.float32) for t in trees])
    n_features = int(params["num_feature"])
    leaf = left < 0
    feature = np.where(leaf, 0, feature)
    if feature.max(initial=0) > FEATURE_MASK or n_features > FEATURE_MASK + 1:
        raise ValueError("too many features for the node table")
    left = np.where(leaf, LEAF, left + starts)
    right = np.where(leaf, LEAF, right + starts)
    order, roots = _preorder(left, right, offsets[:-1])
    nodes = np.empty((len(order), 4), dtype=np.int32)
    new = np.full(len(left) + 1, LEAF, dtype=np.int64)  # old number -> new (LEAF -> LEAF)
    new[order] = np.arange(len(order))
    nodes[:, 0] = new[left[order]]
    nodes[:, 1] = new[right[order]]
    nodes[:, 2] = (feature | np.where(leaf | (default == 0), 0, DEFAULT_LEFT))[order]
    nodes[:, 3] = value.view(np.int32)[order]
    return Forest(
        nodes=nodes,
        roots=roots,
        base_score=_base_score(params["base_score"]),
        n_features=n_features,
    )


def _preorder(
    left: np.ndarray, right: np.ndarray, roots: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The reachable nodes in depth-first pre-order (left first), tree after tree.

    In pre-order a left child follows its parent in memory, so a walk down a tree (and the
    per-decision reduction, which visits each tree depth-first) reads memory mostly forwards,
    which the hardware prefetcher rewards. Unreachable (deleted) nodes are dropped.

    Returns:
        (old node number of each new position, new root of each tree).
    """
    levels = [roots]
    while True:  # the nodes of each depth, level by level (vectorised over all trees)
        inner = levels[-1][left[levels[-1]] >= 0]
        if not len(inner):
            break
        levels.append(np.concatenate([left[inner], right[inner]]))
    size = np.zeros(len(left), dtype=np.int64)  # subtree sizes, bottom-up
    for level in reversed(levels):
        inner = left[level] >= 0
        size[level] = 1
        size[level[inner]] += size[left[level[inner]]] + size[right[level[inner]]]
    position = np.full(len(left), -1, dtype=np.int64)
    new_roots = np.concatenate([[0], np.cumsum(size[roots])[:-1]]).astype(np.int64)
    position[roots] = new_roots
    for level in levels:  # top-down: left child right after its parent, then the right
        inner = level[left[level] >= 0]
        position[left[inner]] = position[inner] + 1
        position[right[inner]] = position[inner] + 1 + size[left[inner]]
    reachable = np.flatnonzero(position >= 0)
    order = np.empty(len(reachable), dtype=np.int64)
    order[position[reachable]] = reachable
    return order, new_roots


def _base_score(text: Any) -> np.float32:
    """XGBoost's base score: ``"[5E-1]"`` (3.x, a vector of one) or ``"5E-1"`` (older)."""
    values = str(text).strip().strip("[]()").split(",")
    if len(values) != 1:
        raise ValueError("a vector base score is not supported")
    return np.float32(values[0])


# --------------------------------------------------------------------------------- UBJSON

_TYPES = {
    ord("i"): ">i1",
    ord("U"): ">u1",
    ord("I"): ">i2",
    ord("l"): ">i4",
    ord("L"): ">i8",
    ord("d"): ">f4",
    ord("D"): ">f8",
}
# scalars: a float32 ("d") comes back as the Python float of the same value
_SCALAR = {ord(m): struct.Struct(">" + code) for m, code in zip("iUIlLdD", "bBhiqfd", strict=True)}


def parse_ubjson(data: bytes) -> Any:
    """Decode UBJSON as XGBoost writes it (typed arrays become native-order numpy arrays).

    Objects become dicts, arrays lists (or numpy arrays when typed), strings str, numbers int
    or float (float32 values keep their float32 value), ``T``/``F``/``Z`` True/False/None.

    Raises:
        ValueError: Malformed or truncated data.
    """
    try:
        value, _ = _Reader(data).value(0)
    except (IndexError, KeyError, UnicodeDecodeError, struct.error, ValueError) as error:
        raise ValueError(f"malformed UBJSON: {error}") from error
    return value


class _Reader:
    """A recursive-descent UBJSON decoder over one buffer (positions passed explicitly)."""

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.view = memoryview(data)

    def _number(self, marker: int, at: int) -> tuple[Any, int]:
        unpack = _SCALAR[marker]
        return unpack.unpack_from(self.data, at)[0], at + unpack.size

    def _length(self, at: int) -> tuple[int, int]:
        length, at = self._number(self.data[at], at + 1)
        if length < 0:
            raise ValueError("negative UBJSON length")
        return length, at

    def _string(self, at: int) -> tuple[str, int]:
        length, at = self._length(at)
        return bytes(self.view[at : at + length]).decode("utf-8"), at + length

    def value(self, at: int) -> tuple[Any, int]:
        data = self.data
        marker = data[at]
        at += 1
        if marker == ord("{"):
            out: dict[str, Any] = {}
            while data[at] != ord("}"):
                key, at = self._string(at)
                out[key], at = self.value(at)
            return out, at + 1
        if marker == ord("["):
            return self._array(at)
        if marker == ord("S"):
            return self._string(at)
        if marker in _TYPES:
            return self._number(marker, at)
        if marker == ord("T"):
            return True, at
        if marker == ord("F"):
            return False, at
        if marker == ord("Z"):
            return None, at
        raise ValueError(f"unknown UBJSON marker {chr(marker)!r} at byte {at - 1}")

    def _array(self, at: int) -> tuple[Any, int]:
        data = self.data
        if data[at] == ord("$"):  # typed: [$<type>#<count><big-endian values>
            dtype = np.dtype(_TYPES[data[at + 1]])
            if data[at + 2] != ord("#"):
                raise ValueError("a typed UBJSON array without a count")
            count, at = self._length(at + 3)
            values = np.frombuffer(self.view, dtype=dtype, count=count, offset=at)
            return values.astype(dtype.newbyteorder("=")), at + count * dtype.itemsize
        items: list[Any] = []
        if data[at] == ord("#"):  # counted: no closing bracket
            count, at = self._length(at + 1)
            for _ in range(count):
                item, at = self.value(at)
                items.append(item)
            return items, at
        while data[at] != ord("]"):
            item, at = self.value(at)
            items.append(item)
        return items, at + 1


# ------------------------------------------------------------------------ compiled kernels


@compiled
def predict_kernel(nodes, values, roots, base, rows, out):  # pragma: no cover - compiled
    n = rows.shape[0]
    for i in range(n):
        out[i] = base
    for t in range(roots.shape[0]):  # tree-major: the tree stays in cache for all rows
        root = roots[t]
        for i in range(n):
            node = root
            while nodes[node, 0] >= 0:
                tag = nodes[node, 2]
                x = rows[i, tag & 0xFFFF]
                if x < values[node, 3]:
                    node = nodes[node, 0]
                elif x != x:  # missing: the default child
                    node = nodes[node, 0] if tag & 0x40000000 else nodes[node, 1]
                else:
                    node = nodes[node, 1]
            out[i] += values[node, 3]  # float32 += float32, tree by tree, as XGBoost adds
