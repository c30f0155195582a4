"""The plant contract (``hoflon_cli.plants.check.check_plant``) over every plant the tests know,
its single-episode API messages, and a broken definition for each kind of rule."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from hoflon_cli.errors import PlantError
from hoflon_cli.plants import PAPER, POLY
from hoflon_cli.plants.check import check_plant
from hoflon_cli.plants.description import load_description, parse_description
from hoflon_cli.plants.loops import LoopRule
from hoflon_cli.plants.paper import PaperMachine
from hoflon_cli.plants.registry import REGISTRY
from hoflon_cli.plants.reward import ProgressProximityReward

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "historian_plant.toml"


def _example_variant(**tables: dict) -> dict:
    """The example description's dict with some of its tables updated."""
    data = copy.deepcopy(load_description(EXAMPLE).to_dict())
    for table, values in tables.items():
        data.setdefault(table, {}).update(values)
    return data


DESCRIBED = {
    "historian_plant": None,  # examples/historian_plant.toml as it is
    "split-gaps": {"log": {"on_gap": "split"}},  # the variant test_import.py imports
    "logged-reward": {"reward": {"form": "column", "column": "R101_REWARD"}},
    "step-integrators-never-held": {"integrators": {"increment": "steps", "hold": "never"}},
    "aae-with-integrators": {"features": {"aae": "with_integrators"}},
}
"""Every described plant the tests use: the example file and variants of its options."""


# ---- every plant meets the contract -------------------------------------------------------------
@pytest.mark.parametrize("definition", list(REGISTRY), ids=lambda d: d.short)
def test_registered_plants_meet_the_contract(definition):
    check_plant(definition)


@pytest.mark.parametrize("variant", list(DESCRIBED))
def test_described_plants_meet_the_contract(variant):
    changes = DESCRIBED[variant]
    if changes is None:
        description = load_description(EXAMPLE)
    else:
        description = parse_description(_example_variant(**changes), f"{variant}.toml")
    definition = description.definition()
    assert not definition.has_simulator  # only the spec rules apply
    check_plant(definition)


# ---- the single-episode API of every simulator ---------------------------------------------------
def _observations(definition, seed: int, n_steps: int = 4) -> np.ndarray:
    plant = definition.make_simulator(n_steps=n_steps)
    spec = plant.spec
    mid = (spec.action_low + spec.action_high) / 2
    observations = [plant.reset(seed=seed)[0]]
    for k in range(n_steps):
        obs, reward, terminated, truncated, info = plant.step(mid)
        observations.append(obs)
        assert info["step"] == k + 1 and np.isfinite(info["metric"])
    with pytest.raises(PlantError, match="already ended"):
        plant.step(mid)
    return np.array(observations)


@pytest.mark.parametrize("definition", list(REGISTRY), ids=lambda d: d.short)
def test_single_episode_api_messages_and_seeds(definition):
    spec = definition.spec
    assert not np.array_equal(_observations(definition, 11), _observations(definition, 12))
    plant = definition.make_simulator()
    assert plant.n_steps == spec.n_steps
    with pytest.raises(PlantError, match="call reset"):
        plant.step(spec.action_low)
    obs, info = plant.reset(seed=0)
    assert info["step"] == 0 and info["state"].ndim == 1
    with pytest.raises(PlantError, match="outside its bounds"):
        plant.step(spec.action_high + 0.5)
    with pytest.raises(PlantError, match="expects actions of shape"):
        plant.step(np.zeros(spec.n_actions + 1))
    with pytest.raises(PlantError, match="non-finite action"):
        plant.step(np.full(spec.n_actions, np.inf))
    with pytest.raises(PlantError, match="n_steps must be at least 1"):
        definition.make_simulator(n_steps=0)


# ---- a broken definition is one line naming the rule -------------------------------------------
class _Coupled(PaperMachine):
    """Each episode's next state leaks the batch mean in: not elementwise over episodes."""

    def transition(self, x, actions):
        return super().transition(x, actions) + 1e-3 * x.mean(axis=0)


class _Unseeded(PaperMachine):
    """Draws its measurement noise from fresh entropy instead of the episode's generator."""

    def measure(self, x, rngs):
        return super().measure(x, [np.random.default_rng() for _ in rngs])


class _Terminating(PaperMachine):
    """Reports a termination the rollout engine would ignore."""

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, True, truncated, info


def _spec(definition, **changes):
    return dataclasses.replace(definition, spec=dataclasses.replace(definition.spec, **changes))


def _paper_with_setpoint_two():
    return _spec(PAPER, setpoint=PAPER.spec.setpoint[:2])


def _poly_bad_action_bounds():
    u_i = dataclasses.replace(POLY.spec.actions[0], low=1.0, high=0.0)
    return _spec(POLY, actions=(u_i, POLY.spec.actions[1]))


BROKEN = {
    "loop rule maps too few integrators": (
        lambda: dataclasses.replace(POLY, loops=LoopRule(loop_map=(0,), increment=1800.0)),
        "the loop rule maps 1 integrators, the spec has 2",
    ),
    "loop rule maps a missing error": (
        lambda: dataclasses.replace(PAPER, loops=LoopRule(loop_map=(0, 1, 2, 3))),
        "maps integrator 'int4' to error 3, but there are 3 errors",
    ),
    "a feature that is no column": (
        lambda: _spec(POLY, aae_features=(*POLY.spec.aae_features, "X")),
        "aae_features names 'X', which is not a dataset column",
    ),
    "critic features not state + actions": (
        lambda: _spec(POLY, critic_features=POLY.spec.critic_features[:-1]),
        "critic_features must be the state_features followed by the actions",
    ),
    "a column missing": (
        lambda: _spec(PAPER, columns=tuple(c for c in PAPER.spec.columns if c != "int3")),
        "the dataset columns lack the integrator 'int3'",
    ),
    "an unknown column": (
        lambda: _spec(PAPER, columns=(*PAPER.spec.columns, "comment")),
        "column 'comment' is neither",
    ),
    "a set-point missing": (_paper_with_setpoint_two, "3 tracked observations but 2 set-points"),
    "an integrator per action missing": (
        lambda: _spec(POLY, integrators=("int_err_P",)),
        "1 integrators for 2 actions",
    ),
    "action bounds out of order": (_poly_bad_action_bounds, "bounds out of order"),
    "reward weights of the wrong length": (
        lambda: dataclasses.replace(PAPER, reward=ProgressProximityReward(error_weights=(1.0,))),
        "the reward weighs 1 errors, the spec has 3",
    ),
    "reward other than the simulator's": (
        lambda: dataclasses.replace(PAPER, reward=ProgressProximityReward(alpha=11.0, sigma=0.2)),
        "the definition's reward is not its default simulator's reward_function",
    ),
    "behaviour with a gain too few": (
        lambda: dataclasses.replace(
            POLY, behaviour=dataclasses.replace(POLY.behaviour, kp=POLY.behaviour.kp[:1])
        ),
        "the behaviour has 1 kp for 2 loops",
    ),
    "simulator ignores n_steps": (
        lambda: dataclasses.replace(
            PAPER, simulator=lambda params, n_steps=None: PaperMachine.from_dict(params)
        ),
        "make_simulator(n_steps=4) runs 250 steps",
    ),
    "episodes coupled through the batch": (
        lambda: dataclasses.replace(PAPER, simulator=_Coupled.from_dict),
        "an episode alone and the same episode in a batch of 3 differ in observations",
    ),
    "noise not from the episode's generator": (
        lambda: dataclasses.replace(PAPER, simulator=_Unseeded.from_dict),
        "the same seeds gave different observations (not deterministic)",
    ),
    "a termination": (
        lambda: dataclasses.replace(PAPER, simulator=_Terminating.from_dict),
        "step 0 of a 4-step episode returned terminated=True",
    ),
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_a_broken_definition_is_refused_naming_the_rule(case):
    make, message = BROKEN[case]
    with pytest.raises(PlantError) as info:
        check_plant(make())
    text = str(info.value)
    assert "\n" not in text and text.startswith("plant "), text
    assert message in text, text


def test_check_plant_wants_a_definition():
    with pytest.raises(PlantError, match="needs a PlantDefinition, got PlantSpec"):
        check_plant(POLY.spec)
