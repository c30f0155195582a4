"""The safety supervisor: clamping, shedding to the fallback, bumpless hand-over and return."""

from __future__ import annotations

import numpy as np
import pytest

from hoflon_cli.control.controller import HoflonController
from hoflon_cli.control.objective import ObjectiveTerms
from hoflon_cli.control.supervisor import (
    FallbackPI,
    Health,
    SafetySupervisor,
    SupervisedController,
    SupervisorConfig,
)
from hoflon_cli.errors import ConfigError
from hoflon_cli.evaluate.closed_loop import evaluate
from hoflon_cli.plants import PAPER, POLY


class _Decision:
    """A stand-in decision: its actions and φ_lat."""

    def __init__(self, actions, phi=0.0):
        self.actions = np.atleast_2d(np.asarray(actions, float))
        n = len(self.actions)
        z = np.zeros(n)
        self.terms = ObjectiveTerms(z, np.full(n, phi), z, z, z, z)


def _supervisor(**settings) -> SafetySupervisor:
    config = SupervisorConfig(move_limit=(0.05, 0.02), clean_samples=2, **settings)
    bounds = (np.array([0, 0, 0, 0, 0.5]), np.array([10, 1, 1, 2, 1.2]))  # scaled
    supervisor = SafetySupervisor(POLY, config, phi_threshold=1.0, observation_bounds=bounds)
    supervisor.reset(1, np.array([[0.5, 0.5]]))
    return supervisor


OBS = np.array([[5.0, 0.001, 1e-8, 0.8, 1.0]])  # a plausible CSTR measurement (scaled)


def test_every_write_is_clamped_to_the_bounds_and_the_move_limit() -> None:
    supervisor = _supervisor()
    verdict = supervisor.step(OBS, _Decision([[0.9, 0.1]]))
    assert verdict.mode[0] == "hoflon" and verdict.reason[0] == ""
    assert np.allclose(verdict.actions, [[0.55, 0.48]]) and verdict.clamped[0]
    assert np.allclose(verdict.proposed, [[0.9, 0.1]])
    supervisor.applied[:] = [[0.99, 0.01]]
    verdict = supervisor.step(OBS, _Decision([[1.5, -0.5]]))
    assert np.allclose(verdict.actions, [[1.0, 0.0]])  # the bounds win over the move limit


@pytest.mark.parametrize(
    ("observations", "health", "decision", "reason"),
    [
        (OBS * np.array([1, 1, 1, np.nan, 1]), Health(), _Decision([[0.6, 0.5]]), "nan"),
        (OBS * np.array([1, 1, 1, 1, 2.0]), Health(), _Decision([[0.6, 0.5]]), "out-of-bounds"),
        (OBS, Health(age_samples=np.array([[0, 0, 0, 5.0, 0]])), _Decision([[0.6, 0.5]]), "stale"),
        (
            OBS,
            Health(bad_status=np.array([[0, 0, 0, 1, 0]])),
            _Decision([[0.6, 0.5]]),
            "bad-status",
        ),
        (OBS, Health(), _Decision([[0.6, 0.5]], phi=3.0), "far-off"),
        (OBS, Health(decision_error="ValueError: boom"), None, "decision-error"),
        (OBS, Health(decision_seconds=5.0), _Decision([[0.6, 0.5]]), "late"),
        (OBS, Health(heartbeat_ok=np.array([False])), _Decision([[0.6, 0.5]]), "heartbeat"),
        (OBS, Health(enabled=np.array([False])), _Decision([[0.6, 0.5]]), "disabled"),
    ],
)
def test_each_fault_sheds_to_the_fallback_in_the_same_sample(
    observations, health, decision, reason
) -> None:
    supervisor = _supervisor()
    before = supervisor.applied.copy()
    verdict = supervisor.step(observations, decision, health)
    assert verdict.mode[0] == "fallback" and verdict.reason[0] == reason
    assert verdict.last_reason[0] == reason
    assert np.all(np.abs(verdict.actions - before) <= supervisor.move_limit + 1e-12)
    assert np.all((verdict.actions >= 0) & (verdict.actions <= 1))


def test_the_hand_back_is_bumpless_and_the_return_waits_for_clean_samples() -> None:
    supervisor = _supervisor()
    supervisor.step(OBS, _Decision([[0.52, 0.5]]))
    in_place = supervisor.applied.copy()
    verdict = supervisor.step(OBS, _Decision([[0.9, 0.9]], phi=9.0))  # far off: shed
    # the fallback PI, back-initialised from the MVs in place, outputs exactly them
    assert verdict.mode[0] == "fallback" and np.allclose(verdict.proposed, in_place)
    verdict = supervisor.step(OBS, _Decision([[0.9, 0.9]]))  # clean sample 1 of 2
    assert verdict.mode[0] == "fallback"
    in_place = supervisor.applied.copy()
    verdict = supervisor.step(OBS, _Decision([[0.9, 0.9]]))  # clean sample 2: HOFLON again
    assert verdict.mode[0] == "hoflon" and verdict.last_reason[0] == "far-off"
    assert np.all(np.abs(verdict.actions - in_place) <= supervisor.move_limit + 1e-12)


def test_the_fallback_can_hold_the_last_mvs_and_settings_are_checked() -> None:
    supervisor = _supervisor(fallback="hold")
    in_place = supervisor.applied.copy()
    verdict = supervisor.step(OBS, None, Health(decision_error="boom"))
    assert np.array_equal(verdict.actions, in_place)
    with pytest.raises(ConfigError, match="move_limit"):
        SupervisorConfig(move_limit=(0.0, 0.1))
    with pytest.raises(ConfigError, match="move_limit needs 2 values"):
        SafetySupervisor(POLY, SupervisorConfig(move_limit=(0.1,)))


def test_the_fallback_pi_back_initialises_on_both_plants() -> None:
    for plant in (POLY, PAPER):
        pi = FallbackPI(plant, SupervisorConfig(), n=2)
        spec = plant.spec
        obs = np.zeros((2, spec.n_observations)) + 0.1
        applied = np.tile((spec.action_low + spec.action_high) / 2 + 0.1, (2, 1))
        pi.back_initialise(np.array([0, 1]), obs, applied)
        out = pi.act(obs, np.array([True, True]), applied)
        assert np.allclose(out, applied)


def test_hoflon_behind_the_supervisor_in_closed_loop(toy) -> None:
    from hoflon_cli.config import load_config
    from hoflon_cli.control.config import ControlConfig

    poly = toy["poly"]
    config = load_config(ControlConfig, POLY, "control", profile="small")
    plain = evaluate(POLY, HoflonController(POLY, poly.critic, poly.aae, config), 2, 0, n_steps=8)
    supervised = SupervisedController(
        HoflonController(POLY, poly.critic, poly.aae, config),
        SafetySupervisor(POLY, SupervisorConfig(move_limit=(1.0, 1.0))),
    )
    rollout = evaluate(POLY, supervised, 2, 0, n_steps=8)
    frame = rollout.frame
    assert {"mode", "fault", "clamped"} <= set(frame.columns)
    assert (frame["mode"] == 1).all() and not frame["clamped"].any()
    # without a fault and with no effective limit the supervisor changes nothing
    cols = list(POLY.spec.columns)
    assert frame[cols].equals(plain.frame[cols])
