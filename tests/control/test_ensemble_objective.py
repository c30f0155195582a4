"""The critic term μ − κσ over a critic ensemble, on the compiled trees and on XGBoost alike.

κ = 0 or a single critic must leave today's decisions untouched; with several members the
compiled walks must give the members' own XGBoost values combined, the exact lines must equal
the full-tree lines, and both backends must take the same decisions.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from hoflon_cli.config import load_config
from hoflon_cli.control.config import ControlConfig
from hoflon_cli.control.decision import DecisionMaker
from hoflon_cli.control.objective import Objective, critic_action_knots
from hoflon_cli.errors import ConfigError
from hoflon_cli.learn.ensemble import CriticEnsemble
from hoflon_cli.plants.registry import get_plant
from tests.control.test_trees import NoManifold, ToyCritic, _candidates, _recorded, _state

PLANTS = ["poly", "paper"]


class ToyEnsemble:
    """Three differently seeded toy critics (anything with ``members`` is an ensemble)."""

    def __init__(self, spec: Any, n: int = 3) -> None:
        self.members = [ToyCritic(spec, seed=s) for s in range(n)]
        self.features = spec.critic_features

    def stacked(self, rows: np.ndarray) -> np.ndarray:
        return np.stack([m.predict(rows) for m in self.members], axis=1)


def _objective(spec: Any, critic: Any, kappa: float, backend: str = "compiled") -> Objective:
    return Objective(
        spec,
        critic,
        NoManifold(spec),
        knots=critic_action_knots(critic, spec),
        exact_lines=True,
        critic_backend=backend,
        kappa=kappa,
    )


@pytest.mark.parametrize("name", PLANTS)
@pytest.mark.parametrize("backend", ["compiled", "xgboost"])
def test_candidates_score_the_members_mean_minus_kappa_sigma(name: str, backend: str) -> None:
    spec = get_plant(name).spec
    ensemble = ToyEnsemble(spec)
    knots = critic_action_knots(ensemble, spec)
    for j, union in enumerate(knots):  # the cells of every member
        for member in ensemble.members:
            assert set(critic_action_knots(member, spec)[j]) <= set(union)
    for kappa in (0.0, 2.5):
        objective = _objective(spec, ensemble, kappa, backend)
        problem = objective.problem(*_state(spec, 4, 1))
        candidates = _candidates(spec, knots, 4, 80, 2)
        got = problem.evaluate(candidates).q_hat.reshape(-1)
        values = ensemble.stacked(
            objective.critic_layout.with_actions(problem._critic_base, candidates)
        )
        expected = values.mean(axis=1) - kappa * values.std(axis=1, ddof=1)
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", PLANTS)
def test_ensemble_lines_equal_the_full_tree_lines_and_the_scores(name: str) -> None:
    spec = get_plant(name).spec
    ensemble = ToyEnsemble(spec)
    state = _state(spec, 5, 3)
    fast = _objective(spec, ensemble, 1.5).problem(*state)
    full = _objective(spec, ensemble, 1.5, "xgboost").problem(*state)
    actions = np.random.default_rng(4).uniform(
        spec.action_low, spec.action_high, (5, spec.n_actions)
    )
    actions[0] = spec.action_low
    q_at = full.evaluate(actions[:, None, :]).q_hat[:, 0]
    for axis in range(spec.n_actions):
        a = fast.critic_line(actions, q_at, axis)
        b = full.critic_line(actions, q_at, axis)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
        candidates, estimate, valid = a
        scored = fast.evaluate(candidates[:, valid]).q_hat
        # the line's values are the candidates' own, up to float32 rounding of the members
        np.testing.assert_allclose(estimate[:, valid], scored, rtol=0, atol=1e-4)


@pytest.mark.parametrize("name", PLANTS)
def test_both_backends_take_the_same_decisions_with_an_ensemble(name: str, toy: Any) -> None:
    plant = toy[name].plant
    config = replace(load_config(ControlConfig, plant, "control", profile="small"), kappa=2.0)
    ensemble = CriticEnsemble([toy[name].critic, toy[name].critic])
    state = _recorded(toy, name, np.array([2, 17, 30]))
    decisions = [
        DecisionMaker(
            plant, ensemble, toy[name].aae, replace(config, critic_backend=backend)
        ).decide(state)
        for backend in ("compiled", "xgboost")
    ]
    np.testing.assert_array_equal(decisions[0].actions, decisions[1].actions)
    np.testing.assert_array_equal(decisions[0].terms.total, decisions[1].terms.total)


@pytest.mark.parametrize("name", PLANTS)
def test_kappa_and_a_one_member_ensemble_leave_todays_actions(name: str, toy: Any) -> None:
    plant = toy[name].plant
    config = load_config(ControlConfig, plant, "control")
    assert config.kappa == 0.0  # the shipped default
    state = _recorded(toy, name, np.array([1, 9, 25, 33]))
    critic, aae = toy[name].critic, toy[name].aae
    today = DecisionMaker(plant, critic, aae, config).decide(state)
    for model, kappa in (
        (critic, 3.0),
        (CriticEnsemble([critic]), 0.0),
        (CriticEnsemble([critic]), 3.0),
    ):
        other = DecisionMaker(plant, model, aae, replace(config, kappa=kappa)).decide(state)
        np.testing.assert_array_equal(other.actions, today.actions)
        np.testing.assert_array_equal(other.terms.total, today.terms.total)
        np.testing.assert_array_equal(other.n_evaluations, today.n_evaluations)


def test_a_negative_kappa_is_refused() -> None:
    with pytest.raises(ConfigError, match="kappa"):
        ControlConfig(kappa=-1.0)
