"""Exact critic lines: Q̂ at every critic cell along one action, read from the trees."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hoflon_cli.control.config import BatchedSolverConfig
from hoflon_cli.control.lines import ActionLattice, float32_cell_range
from hoflon_cli.control.objective import Objective, critic_action_knots
from hoflon_cli.control.solvers import BatchedSolver
from hoflon_cli.learn.forest import read_forest
from hoflon_cli.plants.registry import get_plant

PAPER_PLANT, POLY_PLANT = get_plant("paper"), get_plant("poly")
PAPER, POLY = PAPER_PLANT.spec, POLY_PLANT.spec


class ToyCritic:
    """A small XGBoost ensemble on a plant's critic features, sensitive to the integrators.

    The target has fine structure in every action and a step in every integrator, so the
    trees split on actions at many thresholds and on integrators between held and unheld
    values.
    """

    def __init__(self, spec, seed: int = 0, rounds: int = 40) -> None:
        import xgboost

        self.features = spec.critic_features
        names = list(self.features)
        rng = np.random.default_rng(seed)
        n = 3000
        X = rng.uniform(-1, 1, (n, len(names)))
        for j, name in enumerate(spec.action_names):
            column = names.index(name)
            low, high = spec.action_low[j], spec.action_high[j]
            X[:, column] = rng.uniform(low, high, n)
            edge = rng.uniform(0, 1, n) < 0.1
            X[edge, column] = np.where(rng.uniform(0, 1, edge.sum()) < 0.5, low, high)
        y = np.zeros(n)
        for j, name in enumerate(spec.action_names):
            a = X[:, names.index(name)]
            y += np.sin(9 * (j + 1) * a) + 0.5 * a
        for name in spec.integrators:
            y += 2.0 * (X[:, names.index(name)] > 0.1)
        params = {"max_depth": 6, "eta": 0.3, "tree_method": "hist", "nthread": 1, "seed": seed}
        self.booster_ = xgboost.train(params, xgboost.DMatrix(X, label=y), num_boost_round=rounds)

    def predict(self, X):
        return np.asarray(self.booster_.inplace_predict(np.asarray(X)), dtype=np.float64)


class NoManifold:
    """φ_lat = 0 (so the objective is the critic and the move penalty only)."""

    def __init__(self, spec) -> None:
        self.features = spec.aae_features

    def reconstruction_error(self, X, space="raw"):
        return np.zeros(len(X))


def _problem(spec, critic, n, seed, w=(1.0, 0.0, 0.0), manifold=NoManifold):
    """A step of n episodes with integrators whose held value is far from the unheld one."""
    rng = np.random.default_rng(seed)
    knots = critic_action_knots(critic, spec)
    objective = Objective(spec, critic, manifold(spec), knots=knots, exact_lines=True)
    unheld = rng.uniform(-0.4, 0.6, (n, len(spec.integrators)))
    held = unheld + np.where(unheld > 0.1, -0.5, 0.5)  # the step at 0.1 lies between them
    previous = rng.uniform(spec.action_low, spec.action_high, (n, spec.n_actions))
    problem = objective.problem(
        rng.uniform(-1, 1, (n, len(spec.observations))),
        rng.uniform(-1, 1, (n, len(spec.errors))),
        unheld,
        previous,
        np.tile(np.asarray(w, dtype=float), (n, 1)),
        held,
    )
    return objective, problem, knots


def test_float32_cell_range_holds_exactly_the_values_of_the_cell():
    rng = np.random.default_rng(0)
    edges = np.unique(rng.uniform(0, 1, 40).astype(np.float32))
    x = np.concatenate([rng.uniform(-0.1, 1.1, 20000), edges.astype(np.float64)])
    cell = np.searchsorted(edges, x.astype(np.float32), side="right")
    lower, upper = float32_cell_range(edges, cell)
    assert np.all((x >= lower) & (x <= upper))
    inner = cell > 0
    # the bounds belong to the cell, the next float64 beyond them does not always
    at_lower = np.searchsorted(edges, lower[inner].astype(np.float32), side="right")
    np.testing.assert_array_equal(at_lower, cell[inner])
    top = cell < len(edges)
    at_upper = np.searchsorted(edges, upper[top].astype(np.float32), side="right")
    np.testing.assert_array_equal(at_upper, cell[top])
    # the range reaches half a float32 step below the smallest float32 value of the cell
    first = edges[cell[inner] - 1].astype(np.float64)
    assert np.all(lower[inner] < first)
    assert np.all(np.isneginf(lower[~inner])) and np.all(np.isposinf(upper[~top]))


@pytest.mark.parametrize("spec", [PAPER, POLY], ids=["paper", "poly"])
def test_lines_equal_the_critic_at_every_cell(spec):
    critic = ToyCritic(spec)
    objective, problem, _ = _problem(spec, critic, n=6, seed=1)
    rng = np.random.default_rng(2)
    actions = rng.uniform(spec.action_low, spec.action_high, (6, spec.n_actions))
    actions[0] = spec.action_low  # every action on a bound: every integrator held
    actions[1, 0] = spec.action_high[0]
    q_at = problem.evaluate(actions[:, None, :]).q_hat[:, 0]
    lattice = objective.lines.lattice
    for axis in range(spec.n_actions):
        candidates, estimate, valid = problem.critic_line(actions, q_at, axis)
        size = lattice.sizes[axis]
        assert candidates.shape == (6, size, spec.n_actions) and valid.any()
        truth = problem.evaluate(candidates).q_hat
        scale = np.abs(truth).max()
        np.testing.assert_allclose(estimate[:, valid], truth[:, valid], atol=2e-5 * scale)
        # the candidates sit in their own cells, the other actions unchanged
        index = lattice.index(candidates)[:, :, axis]
        np.testing.assert_array_equal(
            index[:, valid], np.broadcast_to(np.arange(size), index.shape)[:, valid]
        )
        others = np.delete(np.arange(spec.n_actions), axis)
        np.testing.assert_array_equal(
            candidates[:, :, others], np.repeat(actions[:, None, others], size, 1)
        )
        assert np.all(candidates[:, 0, axis] == spec.action_low[axis])
        assert np.all(candidates[:, -1, axis] == spec.action_high[axis])


def test_the_toy_critic_splits_between_held_and_unheld_integrators():
    """The previous test exercises the held/unheld branch of the line walk."""
    critic = ToyCritic(PAPER)
    forest = read_forest(critic.booster_)
    names = list(PAPER.critic_features)
    column = names.index(PAPER.integrators[0])
    inner = ~forest.is_leaf & (forest.feature == column)
    thresholds = forest.threshold[inner]
    assert np.any((thresholds > -0.4) & (thresholds < 0.6))


def test_line_points_are_nearest_to_the_previous_action():
    knots = [np.array([-0.5, 0.0, 0.5])]
    lattice = ActionLattice(np.array([-1.0]), np.array([1.0]), knots)
    assert lattice.sizes == (6,)
    points, valid = lattice.points(0, np.array([0.25, -2.0]))
    assert valid.all()
    # a_{k-1} = 0.25 sits in cell 3 (0 <= a < 0.5): kept there, clipped to the others' edges
    assert points[0, 3] == 0.25 and points[0, 0] == -1.0 and points[0, 5] == 1.0
    assert points[0, 2] < 0.0 < points[0, 4] - 0.5 + 1e-6
    np.testing.assert_array_equal(lattice.index(points[:, :, None])[..., 0], [np.arange(6)] * 2)
    assert lattice.split_position(0, np.array([-2.0, -0.5, 0.0, 2.0])).tolist() == [0, 2, 3, 6]


def _line_only(**extra):
    return BatchedSolverConfig(
        global_points=0, line_steps=1, cloud_points=0, refine_rounds=0, polish_rounds=0, **extra
    )


def test_line_search_ends_where_no_single_action_cell_is_better():
    spec = PAPER
    critic = ToyCritic(spec, seed=3)
    objective, problem, knots = _problem(spec, critic, n=5, seed=4, w=(1.0, 0.0, 0.05))
    start = problem.previous.copy()
    solver = BatchedSolver(
        _line_only(line_rounds=4),
        spec.action_low,
        spec.action_high,
        knots,
    )
    result = solver.solve(problem, start)
    without = BatchedSolver(_line_only(line_rounds=0), spec.action_low, spec.action_high, knots)
    assert np.all(result.terms.total >= without.solve(problem, start).terms.total)
    # brute force: every cell along every action, with the critic itself
    for axis in range(spec.n_actions):
        candidates, _, valid = problem.critic_line(result.actions, result.terms.q_hat, axis)
        best = problem.evaluate(candidates[:, valid]).total.max(axis=1)
        assert np.all(best <= result.terms.total + 1e-4)
    assert np.all(result.actions >= spec.action_low) and np.all(result.actions <= spec.action_high)


def test_line_search_runs_from_both_starts_in_the_same_calls():
    spec = PAPER
    critic = ToyCritic(spec, seed=5)
    _, problem, knots = _problem(spec, critic, n=3, seed=6)
    config = _line_only(line_rounds=2, line_from_previous=True)
    solver = BatchedSolver(config, spec.action_low, spec.action_high, knots)
    start = np.random.default_rng(7).uniform(spec.action_low, spec.action_high, (3, 4))
    result = solver.solve(problem, start)  # a warm start away from a_{k-1}: two searches
    # round 0, at most one AAE pass per action and round (both starts in each), one critic call
    assert 2 <= problem.n_calls <= 1 + 2 * spec.n_actions + 1
    assert problem.n_critic_rows <= 3 * solver.rows_per_step
    assert solver.rows_per_step == 1 + 2 * spec.n_actions + 2 * spec.n_actions + 2
    _, again, _ = _problem(spec, critic, n=3, seed=6)
    refined_only = BatchedSolver(
        _line_only(line_rounds=2), spec.action_low, spec.action_high, knots
    )
    assert np.all(result.terms.total >= refined_only.solve(again, start).terms.total)
    alone = BatchedSolver(config, spec.action_low, spec.action_high, knots)
    for i in range(3):
        _, one, _ = _problem(spec, critic, n=3, seed=6)
        single = alone.solve(one.subset(np.array([i])), start[[i]])
        np.testing.assert_array_equal(single.actions[0], result.actions[i])


class SquareManifold(NoManifold):
    """φ_lat = the mean square of the AAE features: positive and different in every cell."""

    def reconstruction_error(self, X, space="raw"):
        return np.mean(np.asarray(X) ** 2, axis=1)


def test_cells_that_cannot_win_skip_the_aae_and_change_nothing():
    spec = PAPER
    critic = ToyCritic(spec, seed=8)
    knots = critic_action_knots(critic, spec)
    objective = Objective(spec, critic, SquareManifold(spec), knots=knots, exact_lines=True)
    rng = np.random.default_rng(9)
    n = 6
    problem = objective.problem(
        rng.uniform(-1, 1, (n, len(spec.observations))),
        rng.uniform(-1, 1, (n, len(spec.errors))),
        rng.uniform(-0.4, 0.6, (n, len(spec.integrators))),
        rng.uniform(spec.action_low, spec.action_high, (n, spec.n_actions)),
        np.tile([1.0, 2.0, 0.3], (n, 1)),
    )
    action = rng.uniform(spec.action_low, spec.action_high, (n, spec.n_actions))
    here = problem.evaluate(action[:, None, :]).take((slice(None), 0))
    for axis in range(spec.n_actions):
        candidates, estimate, _ = problem.critic_line(action, here.q_hat, axis)
        before = problem.n_rows
        full = problem.evaluate_in_cell(candidates, estimate)
        scored = problem.n_rows - before
        pruned = problem.evaluate_in_cell(candidates, estimate, beat=here.total)
        kept = np.isfinite(pruned.total)
        assert 0 < problem.n_rows - before - scored < scored  # fewer AAE rows, not none
        for name in ("q_hat", "phi_lat", "move_sq", "value", "manifold", "move"):
            np.testing.assert_array_equal(getattr(pruned, name)[kept], getattr(full, name)[kept])
        floor = np.broadcast_to(here.total[:, None], full.total.shape)
        assert np.all(full.total[~kept] <= floor[~kept])  # none of them could have won
        assert np.all(pruned.total[~kept] == -np.inf)
        best = np.where(full.total.max(axis=1) > here.total, full.total.argmax(axis=1), -1)
        best_pruned = np.where(kept.any(axis=1), pruned.total.argmax(axis=1), -1)
        assert best.tolist() == best_pruned.tolist()


def test_pruning_leaves_every_choice_of_the_solver_unchanged(monkeypatch):
    from hoflon_cli.control.objective import StepProblem

    spec = PAPER
    critic = ToyCritic(spec, seed=10)
    config = BatchedSolverConfig(
        global_points=4,
        line_steps=2,
        cloud_points=2,
        refine_rounds=1,
        line_rounds=2,
        line_from_previous=True,
        polish_rounds=4,
    )

    def solve():
        _, problem, knots = _problem(spec, critic, 8, 11, (1.0, 2.0, 0.3), SquareManifold)
        solver = BatchedSolver(config, spec.action_low, spec.action_high, knots)
        start = np.random.default_rng(12).uniform(spec.action_low, spec.action_high, (8, 4))
        return solver.solve(problem, start), problem.n_rows

    pruned, pruned_rows = solve()
    original = StepProblem.evaluate_in_cell

    def score_all(self, candidates, q_hat, beat=None, only=None):
        return original(self, candidates, q_hat, only=only)

    monkeypatch.setattr(StepProblem, "evaluate_in_cell", score_all)
    full, full_rows = solve()
    np.testing.assert_array_equal(pruned.actions, full.actions)
    np.testing.assert_array_equal(pruned.terms.total, full.terms.total)
    assert pruned_rows < full_rows


def test_objectives_without_trees_have_no_lines():
    class Smooth:
        features = POLY.critic_features

        def predict(self, X):
            return -np.sum(np.asarray(X) ** 2, axis=1)

    knots = [np.linspace(0.1, 0.9, 5), np.linspace(0.501, 0.539, 5)]
    objective = Objective(POLY, Smooth(), NoManifold(POLY), knots=knots, exact_lines=True)
    assert objective.lines is None
    problem = objective.problem(
        np.zeros((1, 5)),
        np.zeros((1, 2)),
        np.zeros((1, 2)),
        np.full((1, 2), 0.5),
        np.array([[1.0, 0.0, 0.0]]),
    )
    assert not problem.has_lines
    with pytest.raises(ValueError, match="exact_lines"):
        problem.critic_line(np.full((1, 2), 0.5), np.zeros(1), 0)


def test_shipped_settings_turn_the_line_searches_on_where_they_were_chosen():
    from hoflon_cli.config import load_config
    from hoflon_cli.control.config import ControlConfig

    poly = load_config(ControlConfig, POLY_PLANT, "control").batched
    paper = load_config(ControlConfig, PAPER_PLANT, "control").batched
    exact = load_config(ControlConfig, PAPER_PLANT, "control", profile="exact").batched
    fast = load_config(ControlConfig, PAPER_PLANT, "control", profile="fast").batched
    assert poly.line_rounds == 2 and not poly.line_from_previous
    assert paper.line_rounds == 2 and paper.line_from_previous
    assert fast.line_rounds == 0  # the cheap profile stays without them
    # the exact profile adds refinement rounds before the same line searches
    assert exact.refine_rounds > paper.refine_rounds
    assert replace(exact, refine_rounds=paper.refine_rounds) == paper
