"""The compiled critic of the online step: trees reduced per decision, equal to XGBoost bit for bit.

The reduced trees must score every candidate exactly as XGBoost scores its full critic row
(held integrators on bounds, thresholds hit exactly, actions beyond the box), walk the exact
lines exactly as the full-tree walk does, give every episode the same numbers whatever batch
it is reduced in, and leave every decision unchanged.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from hoflon_cli.config import load_config
from hoflon_cli.control.config import ControlConfig
from hoflon_cli.control.decision import DecisionMaker, DecisionState
from hoflon_cli.control.objective import Objective, critic_action_knots
from hoflon_cli.errors import ConfigError
from hoflon_cli.plants.registry import get_plant

PLANTS = ["poly", "paper"]


class ToyCritic:
    """XGBoost trees with fine structure in every action and a step in every integrator."""

    def __init__(self, spec: Any, seed: int = 0, rounds: int = 30) -> None:
        import xgboost

        self.features = spec.critic_features
        names = list(self.features)
        rng = np.random.default_rng(seed)
        X = rng.uniform(-1, 1, (3000, len(names)))
        for j, name in enumerate(spec.action_names):
            low, high = spec.action_low[j], spec.action_high[j]
            X[:, names.index(name)] = rng.uniform(low, high, 3000)
            edge = rng.uniform(0, 1, 3000) < 0.1
            X[edge, names.index(name)] = np.where(rng.uniform(0, 1, edge.sum()) < 0.5, low, high)
        y = sum(np.sin(9 * (j + 1) * X[:, names.index(a)]) for j, a in enumerate(spec.action_names))
        y = y + sum(2.0 * (X[:, names.index(i)] > 0.1) for i in spec.integrators)
        params = {"max_depth": 6, "eta": 0.3, "tree_method": "hist", "nthread": 1, "seed": seed}
        self.booster_ = xgboost.train(params, xgboost.DMatrix(X, label=y), num_boost_round=rounds)

    def predict(self, X: Any) -> np.ndarray:
        return np.asarray(self.booster_.inplace_predict(np.asarray(X)), dtype=np.float64)


class NoManifold:
    def __init__(self, spec: Any) -> None:
        self.features = spec.aae_features

    def reconstruction_error(self, X: Any, space: str = "raw") -> np.ndarray:
        return np.mean(np.asarray(X) ** 2, axis=1)


def _critics(name: str, toy: Any) -> list[Any]:
    spec = get_plant(name).spec
    return [toy[name].critic, ToyCritic(spec)]


def _objective(spec: Any, critic: Any, backend: str = "compiled") -> Objective:
    knots = critic_action_knots(critic, spec)
    return Objective(
        spec, critic, NoManifold(spec), knots=knots, exact_lines=True, critic_backend=backend
    )


def _state(spec: Any, n: int, seed: int, held: bool = True) -> tuple[Any, ...]:
    """A step of n episodes whose held integrators lie far from the unheld ones."""
    rng = np.random.default_rng(seed)
    unheld = rng.uniform(-0.4, 0.6, (n, len(spec.integrators)))
    return (
        rng.uniform(-1, 1, (n, len(spec.observations))),
        rng.uniform(-1, 1, (n, len(spec.errors))),
        unheld,
        rng.uniform(spec.action_low, spec.action_high, (n, spec.n_actions)),
        np.tile([1.0, 0.5, 0.1], (n, 1)),
        unheld + np.where(unheld > 0.1, -0.5, 0.5) if held else None,
    )


def _candidates(spec: Any, knots: list[np.ndarray], n: int, m: int, seed: int) -> np.ndarray:
    """Candidates anywhere, on the bounds, beyond them, on thresholds and one ulp beside."""
    rng = np.random.default_rng(seed)
    low, high = spec.action_low, spec.action_high
    c = rng.uniform(low, high, (n, m, spec.n_actions))
    c[:, :10] = np.where(rng.uniform(size=(n, 10, spec.n_actions)) < 0.5, low, high)
    c[:, 10:15] = rng.uniform(low - 0.5, high + 0.5, (n, 5, spec.n_actions))
    for j, values in enumerate(knots):
        if len(values):
            t = rng.choice(values, (n, 30)).astype(np.float32)
            c[:, 15:25, j] = t[:, :10]
            c[:, 25:35, j] = np.nextafter(t[:, 10:20], np.float32(-np.inf))
            c[:, 35:45, j] = np.nextafter(t[:, 20:30], np.float32(np.inf))
    return c


@pytest.mark.parametrize("name", PLANTS)
@pytest.mark.parametrize("held", [True, False], ids=["held", "never-held"])
def test_reduced_trees_score_every_candidate_exactly_as_xgboost(
    name: str, held: bool, toy: Any
) -> None:
    spec = get_plant(name).spec
    for critic in _critics(name, toy):
        objective = _objective(spec, critic)
        problem = objective.problem(*_state(spec, 5, 1, held))
        candidates = _candidates(spec, critic_action_knots(critic, spec), 5, 120, 2)
        got = problem.evaluate(candidates).q_hat
        rows = objective.critic_layout.with_actions(problem._critic_base, candidates)
        np.testing.assert_array_equal(got.reshape(-1), critic.predict(rows))
        assert problem.n_critic_rows == candidates.shape[0] * candidates.shape[1]
        # the full-row walk of the same trees, as logged rows are scored
        np.testing.assert_array_equal(objective.q_hat(rows), critic.predict(rows))


@pytest.mark.parametrize("name", PLANTS)
def test_reduced_lines_equal_the_full_tree_walk_bit_for_bit(name: str, toy: Any) -> None:
    spec = get_plant(name).spec
    for critic in _critics(name, toy):
        for held in (True, False):
            state = _state(spec, 6, 3, held)
            fast = _objective(spec, critic).problem(*state)
            full = _objective(spec, critic, "xgboost").problem(*state)
            actions = np.random.default_rng(4).uniform(
                spec.action_low, spec.action_high, (6, spec.n_actions)
            )
            actions[0] = spec.action_low  # every integrator held
            actions[1, 0] = spec.action_high[0]
            q_at = full.evaluate(actions[:, None, :]).q_hat[:, 0]
            for axis in range(spec.n_actions):
                a = fast.critic_line(actions, q_at, axis)
                b = full.critic_line(actions, q_at, axis)
                for x, y in zip(a, b, strict=True):
                    np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("name", PLANTS)
def test_an_episode_gets_the_same_numbers_in_any_batch(name: str, toy: Any) -> None:
    spec = get_plant(name).spec
    critic = toy[name].critic
    objective = _objective(spec, critic)
    state = _state(spec, 7, 5)
    together = objective.problem(*state)
    candidates = _candidates(spec, critic_action_knots(critic, spec), 7, 60, 6)
    actions = candidates[:, 50]
    q_all = together.evaluate(candidates).q_hat
    lines_all = [together.critic_line(actions, q_all[:, 50], j)[1] for j in range(spec.n_actions)]
    for i in (0, 3, 6):
        alone = objective.problem(*(None if s is None else s[[i]] for s in state))
        np.testing.assert_array_equal(alone.evaluate(candidates[[i]]).q_hat[0], q_all[i])
        for j in range(spec.n_actions):
            line = alone.critic_line(actions[[i]], q_all[[i], 50], j)[1]
            np.testing.assert_array_equal(line[0], lines_all[j][i])
    # a subset shares the batch's reduced trees and gives the same numbers again
    part = together.subset(np.array([6, 0, 6]))
    np.testing.assert_array_equal(part.evaluate(candidates[[6, 0, 6]]).q_hat, q_all[[6, 0, 6]])


def test_the_node_table_grows_without_changing_anything(toy: Any) -> None:
    spec = get_plant("paper").spec
    critic = toy["paper"].critic
    roomy, tight = _objective(spec, critic), _objective(spec, critic)
    assert roomy.trees is not None and tight.trees is not None
    tight.trees._room = 1  # one node per episode: the kernel runs out of room and retries
    state = _state(spec, 4, 7)
    candidates = _candidates(spec, critic_action_knots(critic, spec), 4, 50, 8)
    np.testing.assert_array_equal(
        tight.problem(*state).evaluate(candidates).q_hat,
        roomy.problem(*state).evaluate(candidates).q_hat,
    )
    assert tight.trees._room > 1


def test_a_line_needs_the_lattice_the_trees_were_reduced_with(toy: Any) -> None:
    spec = get_plant("paper").spec
    critic = toy["paper"].critic
    lined = _objective(spec, critic)
    plain = Objective(spec, critic, NoManifold(spec), knots=critic_action_knots(critic, spec))
    assert lined.trees is not None and plain.trees is not None and plain.trees.lattice is None
    state = _state(spec, 2, 9)
    edges = lined.trees.line_edges(0)
    actions = np.tile(spec.action_low, (2, 1))
    reduced = plain.problem(*state).reduced  # no lattice: its nodes carry no split positions
    with pytest.raises(ValueError, match="lattice these trees were reduced with"):
        reduced.line(actions, 0, edges, spec.action_low, spec.action_high)
    shorter = (edges[0][:-1], edges[1], edges[2])  # another lattice along the same action
    with pytest.raises(ValueError, match="lattice these trees were reduced with"):
        lined.problem(*state).reduced.line(actions, 0, shorter, spec.action_low, spec.action_high)


def test_missing_actions_are_scored_on_full_rows(toy: Any) -> None:
    spec = get_plant("poly").spec
    critic = toy["poly"].critic
    objective = _objective(spec, critic)
    problem = objective.problem(*_state(spec, 2, 9))
    candidates = _candidates(spec, critic_action_knots(critic, spec), 2, 50, 10)
    candidates[0, 3, 1] = np.nan  # XGBoost sends it to each split's default child
    got = problem.evaluate(candidates).q_hat
    rows = objective.critic_layout.with_actions(problem._critic_base, candidates)
    np.testing.assert_array_equal(got.reshape(-1), critic.predict(rows))


def _recorded(toy: Any, name: str, rows: np.ndarray) -> DecisionState:
    """Logged states of the toy dataset: row k's measurement, row k−1's integrators and action."""
    plant = toy[name].plant
    spec, frame = plant.spec, toy[name].frame
    prev = np.maximum(rows - 1, 0)
    first = frame["step"].to_numpy()[rows] == 0

    def cols(names: Any, at: np.ndarray) -> np.ndarray:
        return frame[list(names)].to_numpy(np.float64)[at]

    held = np.where(first[:, None], 0.0, cols(spec.integrators, prev))
    errors = cols(spec.errors, rows)
    features = plant.loop_features(len(rows))
    features.set_integrators(held)
    config = load_config(ControlConfig, plant, "control")
    initial = np.asarray(config.initial_action, dtype=np.float64)
    previous = np.where(first[:, None], initial, cols(spec.action_names, prev))
    t = config.transient
    return DecisionState(
        cols(spec.observation_names, rows),
        errors,
        features.preview(errors),
        held,
        previous,
        np.tile([t.w_q, t.w_ae, t.w_du], (len(rows), 1)),
    )


@pytest.mark.parametrize("name", PLANTS)
@pytest.mark.parametrize("profile", [None, "small"])
def test_both_backends_take_the_same_decisions(name: str, profile: Any, toy: Any) -> None:
    plant = toy[name].plant
    config = load_config(ControlConfig, plant, "control", profile=profile)
    assert config.critic_backend == "compiled"  # the default
    rows = np.random.default_rng(11).choice(len(toy[name].frame), 6, replace=False)
    state = _recorded(toy, name, rows)
    decisions = []
    for backend in ("compiled", "xgboost"):
        maker = DecisionMaker(
            plant, toy[name].critic, toy[name].aae, replace(config, critic_backend=backend)
        )
        decisions.append(maker.decide(state))
    fast, slow = decisions
    np.testing.assert_array_equal(fast.actions, slow.actions)
    np.testing.assert_array_equal(fast.terms.total, slow.terms.total)
    np.testing.assert_array_equal(fast.n_evaluations, slow.n_evaluations)


def test_the_portfolio_scores_one_candidate_the_same_with_both_backends(toy: Any) -> None:
    plant = toy["poly"].plant
    config = load_config(ControlConfig, plant, "control")
    portfolio = replace(config.portfolio, maxiter=15, direct_maxiter=2)
    state = _recorded(toy, "poly", np.array([3, 40]))
    results = []
    for backend in ("compiled", "xgboost"):
        settings = replace(config, solver="portfolio", portfolio=portfolio, critic_backend=backend)
        maker = DecisionMaker(plant, toy["poly"].critic, toy["poly"].aae, settings)
        results.append(maker.decide(state))
    np.testing.assert_array_equal(results[0].actions, results[1].actions)
    np.testing.assert_array_equal(results[0].terms.q_hat, results[1].terms.q_hat)


def test_an_unknown_backend_is_refused() -> None:
    with pytest.raises(ConfigError, match="critic_backend"):
        ControlConfig(critic_backend="treelite")  # type: ignore[arg-type]
    spec = get_plant("poly").spec
    with pytest.raises(ValueError, match="backend"):
        Objective(spec, ToyCritic(spec), NoManifold(spec), critic_backend="gpu")


def test_the_packed_trees_pickle_once_and_score_the_same(toy: Any) -> None:
    import pickle

    spec = get_plant("paper").spec
    critic = toy["paper"].critic
    objective = _objective(spec, critic)
    copy = pickle.loads(pickle.dumps(objective))
    assert copy.trees is not None and objective.trees is not None
    assert copy.trees.thr.base is copy.trees.forest  # the threshold view shares the records
    assert "thr" not in objective.trees.__getstate__()  # the records travel once
    state = _state(spec, 3, 12)
    candidates = _candidates(spec, critic_action_knots(critic, spec), 3, 50, 13)
    np.testing.assert_array_equal(
        copy.problem(*state).evaluate(candidates).q_hat,
        objective.problem(*state).evaluate(candidates).q_hat,
    )
