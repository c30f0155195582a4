"""The numba kernels behind :mod:`hoflon_cli.control.trees` and :mod:`hoflon_cli.control.lines`.

Two node tables are walked here.

*The packed critic forest* (:class:`~hoflon_cli.control.trees.CriticTrees`): nodes in
depth-first pre-order, so a left child follows its parent; per node 8 bytes, ``forest[q, 0]``
an int32 code and ``thr[q, 1]`` (the same memory as float32) the split threshold (``x < thr``
goes left) or, at a leaf, its value. The code holds the split feature (bits 0–7),
:data:`DEFAULT_LEFT` (a missing value goes left), :data:`LEAF`, and the offset of the right
child from the node (bits 10–30). ``kind[f]`` says what feature f is: 0 a state feature,
``1 + j`` action j, ``INTEGRATOR + j`` the integrator that action j holds. A line search along
action j finds where a split sends the lattice's cells from the lattice's own edges
(``inner``, ``low``, ``high``: :meth:`~hoflon_cli.control.lines.ActionLattice.split_position`).

*Reduced trees* (:class:`~hoflon_cli.control.trees.ReducedTrees`): per node four int32
``(left, right, feature, flags)`` and a float32 value. The feature indexes a candidate's
vector ``(a_0 … a_{d−1}, b_0 … b_{d−1})`` of float32 actions and on-bound flags (0/1); a bound
split has threshold 0.5, so the held integrator's child is on the right. A leaf points to
itself, so a walk may run a fixed number of steps (the tree's depth; candidates are walked
eight at a time, after the path their group's box takes as a whole). An action split's
``flags`` hold :data:`REDUCED_DEFAULT_LEFT` when its missing value goes left and, in the bits of
:data:`POSITION_MASK`, its position in the lattice of its action
(:meth:`~hoflon_cli.control.lines.ActionLattice.split_position`, computed once per node of the
packed forest), so a line walk never searches the lattice.
"""

from __future__ import annotations

import numpy as np

from hoflon_cli.jit import compiled

__all__ = [
    "DEFAULT_LEFT",
    "LEAF",
    "OFFSET_SHIFT",
    "INTEGRATOR",
    "REDUCED_DEFAULT_LEFT",
    "POSITION_MASK",
    "LANES",
    "predict_kernel",
    "reduce_kernel",
    "score_kernel",
    "reduced_line_kernel",
    "full_line_kernel",
]

DEFAULT_LEFT = 1 << 8
LEAF = 1 << 9
OFFSET_SHIFT = 10
INTEGRATOR = 64
REDUCED_DEFAULT_LEFT = 1 << 30
POSITION_MASK = (1 << 20) - 1
"""Bits of a reduced action split's ``flags`` that hold its lattice position."""
LANES = 8
"""Candidates walked side by side through one reduced tree (independent chains of loads)."""


@compiled
def predict_kernel(forest, thr, roots, base, rows, out):  # pragma: no cover - compiled
    n = rows.shape[0]
    for i in range(n):
        out[i] = base
    for t in range(roots.shape[0]):  # tree-major: the tree stays in cache for all rows
        root = roots[t]
        for i in range(n):
            q = root
            c = forest[q, 0]
            while not c & 512:
                x = rows[i, c & 255]
                go_left = x < thr[q, 1]
                if x != x:  # missing: the default child
                    go_left = (c & 256) != 0
                q = q + 1 if go_left else q + (c >> 10)
                c = forest[q, 0]
            out[i] += thr[q, 1]  # float32 += float32, tree by tree, as XGBoost adds


@compiled
def reduce_kernel(  # pragma: no cover - compiled; tested through CriticTrees.reduce
    forest, thr, kind, position, roots, x, held, unheld, d, nodes, values, out_roots, out_depth
):
    n, n_trees = x.shape[0], roots.shape[0]
    capacity = nodes.shape[0]
    stack_node = np.empty(256, dtype=np.int64)
    stack_link = np.empty(256, dtype=np.int64)  # parent << 1 | side (−1: the root)
    stack_depth = np.empty(256, dtype=np.int64)
    count = 0
    # tree-major: a tree is read from memory once for all lockstep episodes (the reduction
    # is bound by memory: the forest does not fit in cache)
    for t in range(n_trees):
        for e in range(n):
            xe = x[e]
            stack_node[0], stack_link[0], stack_depth[0] = roots[t], -1, 0
            top = 1
            deepest = 0
            while top > 0:
                top -= 1
                q, link, depth = stack_node[top], stack_link[top], stack_depth[top]
                c = forest[q, 0]
                k = 0
                while not c & 512:  # resolve the state splits
                    f = c & 255
                    k = kind[f]
                    if k != 0:
                        if k < 64:  # an action split: kept
                            break
                        axis = k - 64
                        held_left = held[e, axis] < thr[q, 1]
                        if held[e, axis] != held[e, axis]:
                            held_left = (c & 256) != 0
                        unheld_left = unheld[e, axis] < thr[q, 1]
                        if unheld[e, axis] != unheld[e, axis]:
                            unheld_left = (c & 256) != 0
                        if held_left != unheld_left:  # a bound split: kept
                            break
                        q = q + 1 if held_left else q + (c >> 10)
                        k = 0
                    else:
                        v = xe[f]
                        go_left = v < thr[q, 1]
                        if v != v:  # missing: the default child
                            go_left = (c & 256) != 0
                        q = q + 1 if go_left else q + (c >> 10)
                    c = forest[q, 0]
                if count >= capacity or top + 2 > 256:
                    return -1  # the caller retries with more room
                r = count
                count += 1
                if link < 0:
                    out_roots[e, t] = r
                else:
                    nodes[link >> 1, link & 1] = r
                if c & 512:  # a leaf points to itself
                    nodes[r, 0], nodes[r, 1], nodes[r, 2], nodes[r, 3] = r, r, 0, 0
                    values[r] = thr[q, 1]
                    deepest = max(deepest, depth)
                    continue
                right = q + (c >> 10)
                if k < 64:
                    nodes[r, 2] = k - 1
                    nodes[r, 3] = ((c & 256) << 22) | position[q]
                    values[r] = thr[q, 1]
                    left_child, right_child = q + 1, right
                else:  # left: the unheld integrator's child, right: the held one's
                    axis = k - 64
                    nodes[r, 2], nodes[r, 3] = d + axis, 0
                    values[r] = 0.5
                    held_left = held[e, axis] < thr[q, 1]
                    if held[e, axis] != held[e, axis]:
                        held_left = (c & 256) != 0
                    left_child = right if held_left else q + 1
                    right_child = q + 1 if held_left else right
                # the right child waits under the left: children in depth-first order
                stack_node[top], stack_link[top], stack_depth[top] = (
                    right_child,
                    r << 1 | 1,
                    depth + 1,
                )
                stack_node[top + 1], stack_link[top + 1] = left_child, r << 1
                stack_depth[top + 1] = depth + 1
                top += 2
            out_depth[e, t] = deepest
    return count


@compiled
def score_kernel(  # pragma: no cover - compiled; tested through ReducedTrees.score
    nodes, values, roots, depth, base, features, out
):
    n, n_trees = roots.shape
    m, width = features.shape[1], features.shape[2]
    groups = (m + 7) // 8
    lo = np.empty((n, groups, width), dtype=np.float32)  # each group's box of features
    hi = np.empty((n, groups, width), dtype=np.float32)
    lane = np.empty(8, dtype=np.int64)
    for e in range(n):
        fe = features[e]
        for k in range(m):
            out[e, k] = base
        for g in range(groups):
            for f in range(width):
                lo[e, g, f] = hi[e, g, f] = fe[8 * g, f]
            for k in range(8 * g + 1, min(8 * g + 8, m)):
                for f in range(width):
                    lo[e, g, f] = min(lo[e, g, f], fe[k, f])
                    hi[e, g, f] = max(hi[e, g, f], fe[k, f])
    # tree-major: tree t of every episode lies in one stretch of the node table (the
    # reduction writes it so); each candidate still adds its trees in order
    for t in range(n_trees):
        for e in range(n):
            fe = features[e]
            oe = out[e]
            root = roots[e, t]
            steps = depth[e, t]
            if steps == 0:  # a tree the state resolves completely
                leaf = values[root]
                for k in range(m):
                    oe[k] += leaf
                continue
            for g in range(groups):
                # the path a group of eight shares: splits its whole box passes one way
                q = root
                left = steps
                while left > 0 and nodes[q, 0] != q:
                    if hi[e, g, nodes[q, 2]] < values[q]:
                        q = nodes[q, 0]
                    elif lo[e, g, nodes[q, 2]] >= values[q]:
                        q = nodes[q, 1]
                    else:
                        break
                    left -= 1  # the subtree below is at most this deep
                k = 8 * g
                if nodes[q, 0] == q:
                    leaf = values[q]
                    for j in range(k, min(k + 8, m)):
                        oe[j] += leaf
                elif k + 8 <= m:  # eight independent walks of the same number of steps
                    for u in range(8):
                        lane[u] = q
                    for _ in range(left):
                        for u in range(8):
                            r = lane[u]
                            lane[u] = nodes[r, 1 - np.int64(fe[k + u, nodes[r, 2]] < values[r])]
                    for u in range(8):
                        oe[k + u] += values[lane[u]]  # float32, tree by tree: XGBoost's sum
                else:
                    for j in range(k, m):
                        r = q
                        for _ in range(left):
                            r = nodes[r, 1 - np.int64(fe[j, nodes[r, 2]] < values[r])]
                        oe[j] += values[r]


@compiled
def reduced_line_kernel(  # pragma: no cover - compiled; tested through ReducedTrees.line
    nodes, values, roots, actions, on_bound, axis, size
):
    n, n_trees = roots.shape
    d = actions.shape[1]
    steps = np.zeros((n, size + 1))
    stack_node = np.empty(256, dtype=np.int64)
    stack_lo = np.empty(256, dtype=np.int64)
    stack_hi = np.empty(256, dtype=np.int64)
    # tree-major: tree t of every episode lies in one stretch of the table (the reduction
    # writes it so), read once per call; each episode still adds its trees in order
    for t in range(n_trees):
        for e in range(n):
            stack_node[0], stack_lo[0], stack_hi[0] = roots[e, t], 0, size - 1
            top = 1
            while top > 0:
                top -= 1
                q, lo, hi = stack_node[top], stack_lo[top], stack_hi[top]
                leaf = True
                while nodes[q, 0] != q:
                    left, right, f = nodes[q, 0], nodes[q, 1], nodes[q, 2]
                    if f == axis:  # split on this line's action
                        # the lattice cells left of the split (ActionLattice.split_position)
                        p = nodes[q, 3] & POSITION_MASK
                        if hi >= p:  # the right part waits on the stack
                            stack_node[top], stack_lo[top], stack_hi[top] = right, max(lo, p), hi
                            top += 1
                        if lo >= p:  # no left part
                            leaf = False
                            break
                        q, hi = left, min(hi, p - 1)
                    elif f < d:  # another action, fixed on this line
                        a = actions[e, f]
                        go_left = a < values[q]
                        if a != a:
                            go_left = (nodes[q, 3] & 0x40000000) != 0
                        q = left if go_left else right
                    elif f - d == axis:  # this action's own integrator: held at the bounds
                        if hi == size - 1 and lo < size - 1:  # the upper bound: held
                            stack_node[top], stack_lo[top], stack_hi[top] = right, hi, hi
                            top += 1
                            hi = size - 2
                        if lo == 0 and hi > 0:  # the lower bound: held
                            stack_node[top], stack_lo[top], stack_hi[top] = right, 0, 0
                            top += 1
                            lo = 1
                        q = right if (lo == 0 or lo == size - 1) else left
                    else:  # another action's integrator: held if that action is on a bound
                        q = right if on_bound[e, f - d] else left
                if leaf:
                    steps[e, lo] += values[q]
                    steps[e, hi + 1] -= values[q]
    return steps


@compiled
def full_line_kernel(  # pragma: no cover - compiled; tested through CriticLines.line
    forest, thr, kind, roots, x, held_value, unheld_value, has_integrator, axis, inner, low, high
):
    n = x.shape[0]
    size = len(inner) + 3  # the bound low, the cells between the edges, the bound high
    steps = np.zeros((n, size + 1))
    stack_node = np.empty(256, dtype=np.int64)
    stack_lo = np.empty(256, dtype=np.int64)
    stack_hi = np.empty(256, dtype=np.int64)
    action_kind = axis + 1
    integrator_kind = 64 + axis
    for r in range(roots.shape[0]):  # tree-major: one tree stays in cache for all episodes
        for e in range(n):
            stack_node[0], stack_lo[0], stack_hi[0] = roots[r], 0, size - 1
            top = 1
            while top > 0:
                top -= 1
                q, lo, hi = stack_node[top], stack_lo[top], stack_hi[top]
                leaf = True
                c = forest[q, 0]
                while not c & 512:
                    left, right = q + 1, q + (c >> 10)
                    k = kind[c & 255]
                    t = thr[q, 1]
                    if k == action_kind:
                        # the lattice cells left of the split (ActionLattice.split_position)
                        p = np.searchsorted(inner, t, side="right")
                        p += (low < t) + (high <= t) + (high < t)
                        if hi >= p:  # the right part waits on the stack
                            stack_node[top], stack_lo[top], stack_hi[top] = right, max(lo, p), hi
                            top += 1
                        if lo >= p:  # no left part
                            leaf = False
                            break
                        q, hi = left, min(hi, p - 1)
                    elif has_integrator and k == integrator_kind:
                        h, u = held_value[e], unheld_value[e]
                        to_held = left if h < t else right
                        if h != h:
                            to_held = left if c & 256 else right
                        to_unheld = left if u < t else right
                        if u != u:
                            to_unheld = left if c & 256 else right
                        if to_held == to_unheld:
                            q = to_held
                        else:
                            if hi == size - 1 and lo < size - 1:  # the upper bound: held
                                stack_node[top], stack_lo[top], stack_hi[top] = to_held, hi, hi
                                top += 1
                                hi = size - 2
                            if lo == 0 and hi > 0:  # the lower bound: held
                                stack_node[top], stack_lo[top], stack_hi[top] = to_held, 0, 0
                                top += 1
                                lo = 1
                            q = to_held if (lo == 0 or lo == size - 1) else to_unheld
                    else:
                        v = x[e, c & 255]
                        go_left = v < t
                        if v != v:  # missing: the default child
                            go_left = (c & 256) != 0
                        q = left if go_left else right
                    c = forest[q, 0]
                if leaf:
                    steps[e, lo] += thr[q, 1]
                    steps[e, hi + 1] -= thr[q, 1]
    return steps
