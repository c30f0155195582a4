"""The HOFLON objective, term by term, with numbers worked by hand (docs/method.md §6)."""

from __future__ import annotations

import numpy as np
import pytest

from hoflon_cli.control.objective import (
    FeatureLayout,
    Objective,
    ObjectiveScales,
    critic_action_knots,
    objective_terms,
)
from hoflon_cli.errors import ArtifactError
from hoflon_cli.plants.registry import get_plant

POLY = get_plant("poly").spec


class LinearCritic:
    """Q̂ = 1·P + 10·int_err_P + 2·u_I − 4·u_Tc (other coefficients zero)."""

    features = POLY.critic_features

    def predict(self, X: np.ndarray) -> np.ndarray:
        names = list(self.features)
        X = np.asarray(X)
        return (
            X[:, names.index("P")]
            + 10 * X[:, names.index("int_err_P")]
            + 2 * X[:, names.index("u_I")]
            - 4 * X[:, names.index("u_Tc")]
        )


class DistanceManifold:
    """φ_lat = mean over the 9 features of (x − centre)²; 4× that in the scaled space."""

    features = POLY.aae_features

    def __init__(self, centre: np.ndarray) -> None:
        self.centre = centre

    def reconstruction_error(self, X: np.ndarray, space: str = "raw") -> np.ndarray:
        error = np.mean((np.asarray(X) - self.centre) ** 2, axis=1)
        return 4 * error if space == "scaled" else error


def test_objective_terms_by_hand():
    # move: (0.5-0.2)^2 + (0.5-0.1)^2 = 0.09 + 0.16 = 0.25
    terms = objective_terms(
        np.array([10.0]),
        np.array([0.2]),
        np.array([[0.5, 0.5]]),
        np.array([0.2, 0.1]),
        6.0,
        0.5,
        0.025,
    )
    assert terms.move_sq[0] == pytest.approx(0.25)
    assert terms.value[0] == pytest.approx(60.0)  # 6 * 10
    assert terms.manifold[0] == pytest.approx(0.1)  # 0.5 * 0.2
    assert terms.move[0] == pytest.approx(0.00625)  # 0.025 * 0.25
    assert terms.total[0] == pytest.approx(59.89375)


def test_objective_terms_normalised_by_hand():
    terms = objective_terms(
        np.array([10.0]),
        np.array([0.2]),
        np.array([[0.5, 0.5]]),
        np.array([0.2, 0.1]),
        6.0,
        0.5,
        0.025,
        ObjectiveScales(q=2.0, phi=0.1),
    )
    assert terms.value[0] == pytest.approx(30.0)  # 6 * 10 / 2
    assert terms.manifold[0] == pytest.approx(1.0)  # 0.5 * 0.2 / 0.1
    assert terms.total[0] == pytest.approx(30.0 - 1.0 - 0.00625)


def test_objective_terms_broadcast_per_episode_weights():
    q = np.array([[1.0, 2.0], [3.0, 4.0]])
    phi = np.zeros((2, 2))
    actions = np.zeros((2, 2, 2))
    terms = objective_terms(q, phi, actions, np.zeros((2, 1, 2)), np.array([[1.0], [10.0]]), 0, 0)
    np.testing.assert_allclose(terms.total, [[1.0, 2.0], [30.0, 40.0]])


def _step_problem(phi_space: str = "raw"):
    obs = np.array([[5.0, 0.1, 0.01, 0.5, 1.0]])
    errors = np.array([[0.5, 0.0]])
    advanced = np.array([[0.9, 0.1]])
    held = np.array([[0.0, 0.05]])
    # the manifold's centre is the state part with actions [0.3, 0.5]
    centre = np.array([5.0, 0.1, 0.01, 0.5, 1.0, 0.5, 0.0, 0.3, 0.5])
    objective = Objective(POLY, LinearCritic(), DistanceManifold(centre), phi_space=phi_space)
    weights = np.array([[6.0, 0.5, 0.025]])
    return objective.problem(obs, errors, advanced, np.array([[0.2, 0.1]]), weights, held)


def test_step_problem_interior_candidate_by_hand():
    problem = _step_problem()
    terms = problem.evaluate(np.array([[[0.3, 0.5]]]))
    # Q = P + 10·int_P + 2·u_I − 4·u_Tc = 0.5 + 9 + 0.6 − 2 = 8.1 (integrator advanced)
    assert terms.q_hat[0, 0] == pytest.approx(8.1)
    assert terms.phi_lat[0, 0] == pytest.approx(0.0)
    # move = 0.1^2 + 0.4^2 = 0.17
    assert terms.move_sq[0, 0] == pytest.approx(0.17)
    assert terms.total[0, 0] == pytest.approx(6 * 8.1 - 0.025 * 0.17)


def test_step_problem_candidate_on_bound_uses_held_integrator():
    problem = _step_problem()
    terms = problem.evaluate(np.array([[[1.0, 0.5], [0.3, 0.5]]]))
    # u_I on its upper bound: int_err_P is held at 0.0, so Q = 0.5 + 0 + 2 − 2 = 0.5
    assert terms.q_hat[0, 0] == pytest.approx(0.5)
    assert terms.q_hat[0, 1] == pytest.approx(8.1)
    # φ = (1.0 − 0.3)^2 / 9 = 0.054444…
    assert terms.phi_lat[0, 0] == pytest.approx(0.49 / 9)
    # move = 0.8^2 + 0.4^2 = 0.8
    assert terms.total[0, 0] == pytest.approx(6 * 0.5 - 0.5 * 0.49 / 9 - 0.025 * 0.8)
    assert problem.n_calls == 1 and problem.n_rows == 2


def test_scaled_space_is_passed_to_the_manifold():
    problem = _step_problem("scaled")
    terms = problem.evaluate(np.array([[[1.0, 0.5]]]))
    assert terms.phi_lat[0, 0] == pytest.approx(4 * 0.49 / 9)


def test_evaluate_one_matches_batch():
    problem = _step_problem()
    batch = problem.evaluate(np.array([[[0.7, 0.52]]])).total[0, 0]
    assert problem.evaluate_one(0, np.array([0.7, 0.52])) == pytest.approx(batch, abs=0)


def test_layout_rejects_unknown_feature():
    with pytest.raises(ArtifactError, match="'bogus'"):
        FeatureLayout(POLY, ("M", "bogus"), "critic")


class TinyXGBCritic:
    """A 20-tree XGBoost critic on synthetic poly rows (has ``booster_`` like QCritic)."""

    features = POLY.critic_features

    def __init__(self) -> None:
        import xgboost

        rng = np.random.default_rng(0)
        X = rng.uniform(0, 1, (400, len(self.features)))
        X[:, -1] = rng.uniform(0.50, 0.54, 400)  # u_Tc in its sliver
        y = 50 * X[:, -2] + 400 * np.sin(60 * X[:, -1]) + 10 * X[:, 7]
        params = {"max_depth": 4, "eta": 0.3, "tree_method": "hist", "nthread": 1, "seed": 0}
        self.booster_ = xgboost.train(params, xgboost.DMatrix(X, label=y), num_boost_round=20)

    def predict(self, X):
        return np.asarray(self.booster_.inplace_predict(np.asarray(X)), dtype=np.float64)


def test_critic_action_knots_are_the_split_thresholds():
    critic = TinyXGBCritic()
    knots = critic_action_knots(critic, POLY)
    table = critic.booster_.trees_to_dataframe()
    for j, name in enumerate(POLY.action_names):
        column = f"f{list(POLY.critic_features).index(name)}"
        expected = np.unique(table.loc[table["Feature"] == column, "Split"].to_numpy())
        np.testing.assert_allclose(knots[j], expected, rtol=1e-7)
    assert len(knots[1]) > 3 and np.all((knots[1] > 0.49) & (knots[1] < 0.55))
    assert critic_action_knots(LinearCritic(), POLY) is None


def test_cell_sharing_is_exact_even_on_thresholds():
    critic = TinyXGBCritic()
    knots = critic_action_knots(critic, POLY)
    centre = np.zeros(9)
    # the xgboost backend shares rows; the compiled one scores every candidate on reduced trees
    objective = Objective(
        POLY, critic, DistanceManifold(centre), knots=knots, critic_backend="xgboost"
    )
    compiled = Objective(POLY, critic, DistanceManifold(centre), knots=knots)
    rng = np.random.default_rng(1)
    n, m = 3, 300
    candidates = rng.uniform(0, 1, (n, m, 2))
    candidates[..., 1] = rng.uniform(0.49, 0.55, (n, m))
    # on a threshold, one float32 ulp either side, and on the bounds
    t = rng.choice(knots[1], (n, 60)).astype(np.float32)
    candidates[:, :20, 1] = t[:, :20]
    candidates[:, 20:40, 1] = np.nextafter(t[:, 20:40], np.float32(0))
    candidates[:, 40:60, 1] = np.nextafter(t[:, 40:60], np.float32(1))
    candidates[:, 60:70, 0] = 1.0
    candidates[:, 70:80] = candidates[:, 60:70]  # exact duplicates share a row
    state = (
        rng.uniform(0, 1, (n, 5)),
        rng.uniform(0, 1, (n, 2)),
        rng.uniform(0, 1, (n, 2)),
        np.zeros((n, 2)),
        np.tile([1.0, 0.0, 0.0], (n, 1)),
        np.zeros((n, 2)),
    )
    problem = objective.problem(*state)
    shared = problem.evaluate(candidates).q_hat
    rows = objective.critic_layout.with_actions(problem._critic_base, candidates)
    np.testing.assert_array_equal(shared.reshape(-1), critic.predict(rows))
    assert problem.n_critic_rows < n * m
    np.testing.assert_array_equal(compiled.problem(*state).evaluate(candidates).q_hat, shared)
