"""The one decision function: the controller and shadow mode both take DecisionMaker.decide.

Each test builds the decision's state by hand (errors from the loop features, the unheld
integrators ``preview`` gives, the held ones, a_{k−1}, the WeightSchedule's weights) and checks
that the closed-loop controller and the shadow replay choose exactly the actions
``DecisionMaker.decide`` returns for it, with the toy store's trained models.
"""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.config import load_config
from hoflon_cli.control.config import ControlConfig
from hoflon_cli.control.controller import HoflonController, WeightSchedule
from hoflon_cli.control.decision import DecisionMaker, DecisionState, initial_action
from hoflon_cli.control.objective import Objective, critic_action_knots
from hoflon_cli.evaluate.shadow import ShadowConfig, shadow_replay
from hoflon_cli.plants.loops import bound_hold_mask

PLANTS = ["poly", "paper"]


def _control(plant: Any, profile: str | None = None) -> ControlConfig:
    return load_config(ControlConfig, plant, "control", profile=profile)


def _first_steps(frame: pd.DataFrame, runs: int, steps: int) -> pd.DataFrame:
    """The first ``steps`` rows of the first ``runs`` runs (still grouped by run, step order)."""
    chosen = sorted(frame["run_id"].unique())[:runs]
    part = frame[frame["run_id"].isin(chosen) & (frame["step"] < steps)]
    return part.reset_index(drop=True)


def _logged(frame: pd.DataFrame, spec: Any, names: Any) -> np.ndarray:
    """(n_runs, n_steps, len(names)) logged columns, runs in lockstep."""
    n_runs = frame["run_id"].nunique()
    return frame[list(names)].to_numpy(np.float64).reshape(n_runs, -1, len(names))


# --------------------------------------------------------------------------- (a) controller


@pytest.mark.parametrize("name", PLANTS)
def test_the_controller_acts_exactly_as_the_decision_function(name: str, toy: Any) -> None:
    plant, spec = toy[name].plant, toy[name].plant.spec
    config = _control(plant, "small")
    assert config.exact_lines  # the small profile keeps the line searches
    controller = HoflonController(plant, toy[name].critic, toy[name].aae, config)
    decision = DecisionMaker(plant, toy[name].critic, toy[name].aae, config)
    part = _first_steps(toy[name].frame, runs=3, steps=12)
    observations = _logged(part, spec, spec.observation_names)  # measurements to act on
    n, n_steps = observations.shape[:2]

    controller.reset([np.random.default_rng(i) for i in range(n)])
    features = plant.loop_features(n)
    schedule = WeightSchedule(config, len(spec.errors))
    schedule.reset(n)
    previous = np.tile(initial_action(spec, config), (n, 1))
    on_bound = False
    for k in range(n_steps):
        y = observations[:, k]
        errors = features.errors(y)
        state = DecisionState(
            observations=y,
            errors=errors,
            integrators=features.preview(errors),  # I_k, nothing held
            held=features.integrators,  # I_{k−1}: the plants hold on a bound
            previous=previous,
            weights=schedule.update(k, errors),
        )
        mine = decision.decide(state)
        acted = controller.act(y)
        np.testing.assert_array_equal(acted, mine.actions)
        log = controller.step_log[-1]
        np.testing.assert_array_equal(log["q_hat"], mine.terms.q_hat)
        np.testing.assert_array_equal(log["phi_lat"], mine.terms.phi_lat)
        np.testing.assert_array_equal(log["objective"], mine.terms.total)
        np.testing.assert_array_equal(log["n_evaluations"], mine.n_evaluations)
        np.testing.assert_array_equal(log["settled"], schedule.settled)
        hold = bound_hold_mask(mine.actions, spec)
        on_bound |= bool(hold.any())
        features.advance(errors, hold)
        np.testing.assert_array_equal(controller.features.integrators, features.integrators)
        previous = mine.actions
    assert controller.step == n_steps
    if name == "poly":  # the toy CSTR controller sits on a bound early: held integrators in play
        assert on_bound


# ------------------------------------------------------------------------------- (b) shadow


def _shadow_states(
    frame: pd.DataFrame, plant: Any, config: ControlConfig
) -> tuple[DecisionState, np.ndarray]:
    """Each logged row's decision state, built run by run from the log (rows in frame order).

    Row k of a run starts from row k−1: its integrators (held; advanced by the logged e_k for
    the unheld variant) and its action a_{k−1} (the configured initial action at k = 0).
    Returns the state of every row and the (rows,) settled flags of the weight schedule.
    """
    spec = plant.spec
    parts: dict[str, list[np.ndarray]] = {
        key: [] for key in ("obs", "err", "unheld", "held", "prev", "w", "settled")
    }
    for _, run in frame.groupby("run_id", sort=False):
        assert run["step"].tolist() == list(range(len(run)))
        obs = run[list(spec.observation_names)].to_numpy(np.float64)
        logged_errors = run[list(spec.errors)].to_numpy(np.float64)
        integrators = run[list(spec.integrators)].to_numpy(np.float64)
        actions = run[list(spec.action_names)].to_numpy(np.float64)
        features = plant.loop_features(1)
        schedule = WeightSchedule(config, len(spec.errors))
        schedule.reset(1)
        previous = initial_action(spec, config)[None, :]
        for k in range(len(run)):
            errors = features.errors(obs[k : k + 1])
            np.testing.assert_allclose(errors[0], logged_errors[k], rtol=0, atol=1e-12)
            errors = logged_errors[k : k + 1]  # the log's own errors, as logged
            parts["obs"].append(obs[k : k + 1])
            parts["err"].append(errors)
            parts["unheld"].append(features.preview(errors))
            parts["held"].append(features.integrators)
            parts["prev"].append(previous)
            parts["w"].append(schedule.update(k, errors))
            parts["settled"].append(schedule.settled.copy())
            features.set_integrators(integrators[k : k + 1])  # the plant followed the log
            previous = actions[k : k + 1]
    joined = {key: np.concatenate(value) for key, value in parts.items()}
    state = DecisionState(
        joined["obs"], joined["err"], joined["unheld"], joined["held"], joined["prev"], joined["w"]
    )
    return state, joined["settled"]


@pytest.mark.parametrize("name", PLANTS)
def test_shadow_recommends_exactly_the_decision_of_each_logged_state(name: str, toy: Any) -> None:
    plant, spec = toy[name].plant, toy[name].plant.spec
    critic, aae = toy[name].critic, toy[name].aae
    config = _control(plant)  # the shipped settings: exact line searches on
    assert config.batched.line_rounds > 0 and config.exact_lines
    frame = _first_steps(toy[name].frame, runs=3, steps=12)
    state, settled = _shadow_states(frame, plant, config)
    # chunks of 20 rows: chunk boundaries fall inside runs and between them
    result = shadow_replay(frame, plant, critic, aae, config, ShadowConfig(chunk_rows=20)).steps
    np.testing.assert_array_equal(result["settled"], settled)
    decision = DecisionMaker(plant, critic, aae, config)
    recommended = result[[f"{a}_recommended" for a in spec.action_names]].to_numpy()
    for i in range(len(frame)):  # one decision per logged row, on that row's state alone
        row = DecisionState(*(getattr(state, f.name)[i : i + 1] for f in fields(state)))
        alone = decision.decide(row)
        np.testing.assert_array_equal(recommended[i], alone.actions[0])
        assert result["q_recommended"][i] == alone.terms.q_hat[0]
        assert result["phi_recommended"][i] == alone.terms.phi_lat[0]
        assert result["objective_recommended"][i] == alone.terms.total[0]
    mine = decision.decide(state)  # all rows at once: the same decisions
    np.testing.assert_array_equal(recommended, mine.actions)
    # the old shadow copy built its objective without the exact lines (so the solver skipped
    # the line searches): it recommends otherwise on some rows, so it would fail the above
    old = DecisionMaker(plant, critic, aae, config)
    old.objective = Objective(
        spec,
        critic,
        aae,
        phi_space=config.phi_space,
        scales=old.scales,
        knots=critic_action_knots(critic, spec),
    )
    assert np.any(old.decide(state).actions != mine.actions)


# ------------------------------------------------------------------------- (c) hold "never"


def _never_holds(plant: Any) -> Any:
    return replace(plant, loops=replace(plant.loops, hold="never"))


class _Spy:
    """Records the state of every ``decide`` call and passes it on."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.states: list[DecisionState] = []
        original = DecisionMaker.decide

        def decide(maker: DecisionMaker, state: DecisionState) -> Any:
            self.states.append(state)
            return original(maker, state)

        monkeypatch.setattr(DecisionMaker, "decide", decide)


def test_a_plant_that_never_holds_passes_no_held_integrators(
    toy: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    poly = toy["poly"]
    plant = _never_holds(poly.plant)
    spec = plant.spec
    config = _control(plant, "small")
    frame = _first_steps(poly.frame, runs=2, steps=8)
    observations = _logged(frame, spec, spec.observation_names)
    n, n_steps = observations.shape[:2]
    spy = _Spy(monkeypatch)

    # the controller: held=None every step, integrators advanced even on a bound
    controller = HoflonController(plant, poly.critic, poly.aae, config)
    controller.reset([np.random.default_rng(i) for i in range(n)])
    features = plant.loop_features(n)
    actions = np.stack([controller.act(observations[:, k]) for k in range(n_steps)], axis=1)
    assert len(spy.states) == n_steps and all(s.held is None for s in spy.states)
    assert features.hold_mask(actions[:, -1]) is None
    assert features.hold_mask(np.tile(spec.action_high, (n, 1))) is None  # not even on a bound
    for k in range(n_steps):
        features.advance(features.errors(observations[:, k]))  # never held
    np.testing.assert_array_equal(controller.features.integrators, features.integrators)
    # held=None scores a candidate on a bound with the unheld integrators
    state = spy.states[-1]
    unheld = replace(state, held=state.integrators)
    maker = controller.decision
    np.testing.assert_array_equal(maker.decide(state).actions, maker.decide(unheld).actions)

    # shadow mode: held=None for every chunk as well
    spy.states.clear()
    shadow_replay(frame, plant, poly.critic, poly.aae, config, ShadowConfig(chunk_rows=5))
    assert len(spy.states) == -(-len(frame) // 5) and all(s.held is None for s in spy.states)

    # the built-in plant (hold "on-bound") does pass them
    spy.states.clear()
    shadow_replay(frame, poly.plant, poly.critic, poly.aae, config)
    assert spy.states and all(s.held is not None for s in spy.states)
