"""Decision-time solvers on stand-in models: the batched search and the authors' portfolio."""

from __future__ import annotations

import numpy as np
import pytest

from hoflon_cli.control.config import BatchedSolverConfig, ControlConfig, PortfolioConfig
from hoflon_cli.control.objective import Objective
from hoflon_cli.control.solvers import (
    ActionWarp,
    BatchedSolver,
    PortfolioSolver,
    line_pattern,
    make_solver,
    unit_pattern,
)
from hoflon_cli.plants.registry import get_plant

POLY = get_plant("poly").spec
PAPER = get_plant("paper").spec


class BowlCritic:
    """Q̂ = −100·(u_I − c_I)² − 1e4·(u_Tc − c_Tc)² with the peak moved by the state (P, T).

    With ``steps`` > 0 the value is quantised (piecewise constant, like a tree ensemble).
    """

    features = POLY.critic_features

    def __init__(self, steps: float = 0.0) -> None:
        self.steps = steps

    def predict(self, X: np.ndarray) -> np.ndarray:
        names = list(self.features)
        X = np.asarray(X)
        c_i = 0.3 + 0.5 * X[:, names.index("P")]
        c_tc = 0.5 + 0.04 * X[:, names.index("T")]
        q = -100 * (X[:, names.index("u_I")] - c_i) ** 2
        q = q - 1e4 * (X[:, names.index("u_Tc")] - c_tc) ** 2
        if self.steps:
            q = np.floor(q / self.steps) * self.steps
        return q


class FlatManifold:
    """φ_lat = 0.01·mean(x²) (smooth, small)."""

    features = POLY.aae_features

    def reconstruction_error(self, X: np.ndarray, space: str = "raw") -> np.ndarray:
        return 0.01 * np.mean(np.asarray(X) ** 2, axis=1)


def _problem(states: np.ndarray, previous: np.ndarray, critic=None, w=(1.0, 1.0, 0.0)):
    n = len(states)
    obs = np.zeros((n, 5))
    obs[:, 3] = states[:, 0]
    obs[:, 4] = states[:, 1]
    objective = Objective(POLY, critic or BowlCritic(), FlatManifold())
    weights = np.tile(np.array(w, dtype=float), (n, 1))
    return objective.problem(obs, np.zeros((n, 2)), np.zeros((n, 2)), previous, weights)


def test_patterns_are_fixed():
    a = unit_pattern(12, 2, seed=3)
    np.testing.assert_array_equal(a, unit_pattern(12, 2, seed=3))
    assert a.shape == (12, 2) and np.all(np.abs(a) <= 1)
    assert not np.array_equal(unit_pattern(12, 2, seed=4), a)
    lines = line_pattern(2, 2)
    # action 0 at steps 1 and 1/2 (+ then −), then action 1
    expected = [[1, 0], [-1, 0], [0.5, 0], [-0.5, 0], [0, 1], [0, -1], [0, 0.5], [0, -0.5]]
    np.testing.assert_array_equal(lines, expected)


def test_batched_finds_a_narrow_peak_in_the_sliver():
    states = np.array([[0.6, 0.55]])  # peak at u_I = 0.6, u_Tc = 0.522
    solver = BatchedSolver(BatchedSolverConfig(), POLY.action_low, POLY.action_high)
    result = solver.solve(_problem(states, np.array([[0.9, 0.5]])), np.array([[0.9, 0.5]]))
    assert abs(result.actions[0, 0] - 0.6) < 0.02
    assert abs(result.actions[0, 1] - 0.522) < 0.002


def test_batched_uses_one_model_call_per_round_for_all_episodes():
    config = BatchedSolverConfig(refine_rounds=2)
    solver = BatchedSolver(config, POLY.action_low, POLY.action_high)
    states = np.random.default_rng(0).uniform(0, 1, (7, 2))
    problem = _problem(states, np.full((7, 2), 0.5))
    result = solver.solve(problem, np.full((7, 2), 0.5))
    assert problem.n_calls == 1 + config.refine_rounds
    assert problem.n_rows == 7 * solver.rows_per_step
    np.testing.assert_array_equal(result.n_evaluations, solver.rows_per_step)


def test_batched_keeps_the_warm_start_when_nothing_is_better():
    class Constant:
        features = POLY.critic_features

        def predict(self, X):
            return np.zeros(len(X))

    start = np.array([[0.41, 0.533]])
    solver = BatchedSolver(BatchedSolverConfig(), POLY.action_low, POLY.action_high)
    problem = _problem(np.zeros((1, 2)), start, Constant(), w=(1.0, 0.0, 1.0))
    result = solver.solve(problem, start)
    np.testing.assert_array_equal(result.actions, start)
    assert result.terms.total[0] == 0.0


def test_batched_results_do_not_depend_on_the_batch():
    rng = np.random.default_rng(1)
    states = rng.uniform(0, 1, (4, 2))
    start = rng.uniform(0, 1, (4, 2))
    solver = BatchedSolver(BatchedSolverConfig(), POLY.action_low, POLY.action_high)
    together = solver.solve(_problem(states, start, BowlCritic(0.5)), start)
    for i in range(4):
        alone = solver.solve(
            _problem(states[i : i + 1], start[i : i + 1], BowlCritic(0.5)), start[i : i + 1]
        )
        np.testing.assert_array_equal(alone.actions[0], together.actions[i])
        assert alone.terms.total[0] == together.terms.total[i]


def test_batched_stays_in_bounds_and_reaches_bounds():
    # the peak is outside the box: the solution must sit on the bound u_I = 1
    states = np.array([[1.6, 0.5]])
    solver = BatchedSolver(BatchedSolverConfig(), POLY.action_low, POLY.action_high)
    result = solver.solve(_problem(states, np.array([[0.5, 0.5]])), np.array([[0.5, 0.5]]))
    assert result.actions[0, 0] == 1.0
    assert np.all(result.actions >= 0) and np.all(result.actions <= 1)


def test_portfolio_poly_finds_the_peak_with_single_row_calls():
    states = np.array([[0.6, 0.55]])
    solver = PortfolioSolver(PortfolioConfig(), POLY.action_low, POLY.action_high)
    problem = _problem(states, np.array([[0.7, 0.5]]))
    result = solver.solve(problem, np.array([[0.7, 0.5]]))
    np.testing.assert_allclose(result.actions[0], [0.6, 0.522], atol=2e-3)
    # every evaluation but the final batched re-scoring is a one-row call
    assert problem.n_calls == problem.n_rows - 1 + 1
    assert result.n_evaluations[0] > 50


def test_portfolio_paper_clips_unbounded_searches():
    config = ControlConfig(
        portfolio=PortfolioConfig(
            methods=("nelder-mead", "powell"),
            maxiter=800,
            powell_bounded=False,
            clip_during_search=True,
        ),
        solver="portfolio",
    )
    solver = make_solver(config, PAPER.action_low, PAPER.action_high)
    assert isinstance(solver, PortfolioSolver)

    class Tilted:
        features = PAPER.critic_features

        def predict(self, X):  # rises without bound in U1: the optimum is on U1 = 1
            names = list(self.features)
            X = np.asarray(X)
            return 5 * X[:, names.index("U1")] - (X[:, names.index("U2")] - 0.2) ** 2

    class Zero:
        features = PAPER.aae_features

        def reconstruction_error(self, X, space="raw"):
            return np.zeros(len(X))

    objective = Objective(PAPER, Tilted(), Zero())
    start = np.array([[0.0, 0.0, 0.0, 0.5]])
    problem = objective.problem(
        np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 4)), start, np.array([[1.0, 0.0, 0.0]])
    )
    result = solver.solve(problem, start)
    assert result.actions[0, 0] == 1.0
    assert abs(result.actions[0, 1] - 0.2) < 1e-3
    assert np.all(np.abs(result.actions) <= 1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_batched_is_no_worse_than_the_portfolio_on_random_states(seed):
    rng = np.random.default_rng(seed)
    states = rng.uniform(0, 1, (4, 2))
    start = np.column_stack([rng.uniform(0, 1, 4), rng.uniform(0.5, 0.54, 4)])
    critic = BowlCritic(steps=0.25)  # piecewise constant, like XGBoost
    batched = BatchedSolver(BatchedSolverConfig(), POLY.action_low, POLY.action_high)
    portfolio = PortfolioSolver(PortfolioConfig(), POLY.action_low, POLY.action_high)
    fast = batched.solve(_problem(states, start, critic), start).terms.total
    slow = portfolio.solve(_problem(states, start, critic), start).terms.total
    # quantised bowls: both reach the top plateau, up to the smooth manifold term
    assert np.all(fast >= slow - 1e-3)


def test_action_warp_spreads_the_critic_cells_evenly():
    knots = [np.array([0.2, 0.4]), np.array([0.50, 0.51, 0.52, 0.53])]
    warp = ActionWarp(np.array([0.0, 0.0]), np.array([1.0, 1.0]), knots)
    assert warp.n_cells == (3, 5)
    z = np.array([[1 / 3, 0.2], [2 / 3, 0.8], [0.0, 1.0]])
    np.testing.assert_allclose(warp.to_action(z), [[0.2, 0.50], [0.4, 0.53], [0.0, 1.0]])
    a = np.array([[0.3, 0.515], [0.9, 0.75]])
    np.testing.assert_allclose(warp.to_action(warp.to_search(a)), a)
    plain = ActionWarp(np.array([-1.0]), np.array([1.0]))
    np.testing.assert_allclose(plain.to_search(np.array([[0.0]])), [[0.5]])


def test_warped_search_resolves_the_sliver():
    # knots concentrated in the u_Tc sliver, as a hist-booster critic's thresholds are
    knots = [np.linspace(0.02, 0.98, 60), np.linspace(0.501, 0.539, 200)]
    states = np.array([[0.6, 0.55]])  # peak at u_I = 0.6, u_Tc = 0.522
    start = np.array([[0.9, 0.505]])
    # the stand-in bowl is smooth, not a tree ensemble: no in-cell polish
    config = BatchedSolverConfig(polish_rounds=0)
    solver = BatchedSolver(config, POLY.action_low, POLY.action_high, knots)
    result = solver.solve(_problem(states, start), start)
    assert abs(result.actions[0, 0] - 0.6) < 0.01
    assert abs(result.actions[0, 1] - 0.522) < 5e-4
