"""Plant descriptions: TOML -> PlantSpec, loop features, reward, defaults, --plant resolution.

A described plant is a definition without a simulator, handed down by whoever resolved it;
nothing is registered in the process (the store keeps the description of an imported plant).
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from hoflon_cli.config import load_config
from hoflon_cli.control.config import ControlConfig
from hoflon_cli.errors import PlantError
from hoflon_cli.jobs.plants import resolve_description, resolve_plant
from hoflon_cli.learn.critic import CriticConfig
from hoflon_cli.plants import POLY
from hoflon_cli.plants.description import (
    DESCRIPTION_KEY,
    description_from_manifest,
    load_description,
    parse_description,
)
from hoflon_cli.plants.loops import LoopFeatures
from hoflon_cli.plants.registry import REGISTRY, get_plant
from hoflon_cli.plants.reward import ProgressProximityReward
from hoflon_cli.policies import PIPolicy
from hoflon_cli.store import ArtifactStore

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "historian_plant.toml"


@pytest.fixture(scope="module")
def raw() -> dict:
    from hoflon_cli.config import read_toml

    return read_toml(EXAMPLE)


def described(raw: dict, **changes) -> dict:
    data = copy.deepcopy(raw)
    for path, value in changes.items():
        table, key = path.split("__")
        if table.startswith("signal"):
            target = data["signal"][int(table[6:])]
        else:
            target = data.setdefault(table, {})
        if value is None:
            target.pop(key, None)
        else:
            target[key] = value
    return data


def test_example_description_gives_the_cstr_columns_and_scaling() -> None:
    spec = load_description(EXAMPLE).spec()
    poly = POLY.spec
    assert spec.id == spec.short == "r101-reactor"
    for name in ("columns", "critic_features", "aae_features", "state_features", "errors"):
        assert getattr(spec, name) == getattr(poly, name), name
    assert spec.setpoint == (1.0, 1.0)
    assert spec.tracked == ("P", "T")
    np.testing.assert_array_equal(spec.action_low, [0.0, 0.0])
    np.testing.assert_array_equal(spec.action_high, [1.0, 1.0])
    # default MV scaling maps [low, high] onto [0, 1]: the CSTR's own u_Tc scaling
    assert spec.signal("u_Tc").offset == 280.0 and spec.signal("u_Tc").scale == 120.0
    assert spec.signal("u_I").to_physical(0.4) == pytest.approx(1.0)
    assert spec.dt_seconds == 1800.0 and spec.n_steps == 200


def test_loop_features_match_the_cstr_pi_columns() -> None:
    description = load_description(EXAMPLE)
    assert description.loop_rule == POLY.loops  # 1800 s per step, logged / 1000, on-bound
    ours = description.definition().loop_features(3)
    pi = PIPolicy(POLY, randomize=False)
    pi.reset([np.random.default_rng(i) for i in range(3)])
    rng = np.random.default_rng(0)
    for _ in range(20):
        obs = rng.uniform(0.0, 2.0, (3, 5))
        actions = pi.act(obs)
        errors = ours.errors(obs)
        hold = (actions <= 0.0) | (actions >= 1.0)
        np.testing.assert_array_equal(ours.hold_mask(actions), hold)
        ours.advance(errors, hold)
        np.testing.assert_array_equal(errors, pi.features.last_errors)
        np.testing.assert_allclose(ours.integrators, pi.features.integrators, rtol=0, atol=0)


def test_progress_proximity_reward_by_hand() -> None:
    errors = np.array([[0.1, 0.0], [0.05, 0.0]])
    rule = ProgressProximityReward(alpha=50.0, sigma=0.05, beta=5000.0, initial_metric=1.0)
    reward = rule.episode(errors, np.zeros((2, 2)))
    # m0 = 0.01: 50(−0.01 + e^−4) + 5000(1 − 0.01); m1 = 0.0025: 50(−0.0025 + e^−1) + 5000·0.0075
    assert reward[0] == pytest.approx(50 * (-0.01 + np.exp(-4.0)) + 4950.0, abs=1e-9)
    assert reward[1] == pytest.approx(50 * (-0.0025 + np.exp(-1.0)) + 37.5, abs=1e-9)
    # no progress term at k = 0 without m_{−1}; move penalty λ·‖Δu‖² from k = 1
    moves = np.array([[0.0, 0.0], [0.5, 0.1]])
    no_start = ProgressProximityReward(alpha=1.0, sigma=1.0, beta=2.0, move_weights=(3.0,))
    assert no_start.episode(errors, moves)[0] == pytest.approx(-0.01 + np.exp(-0.01))
    expected = -0.0025 + np.exp(-0.0025) + 2 * 0.0075 - 3 * 0.26
    assert no_start.episode(errors, moves)[1] == pytest.approx(expected)
    # step by step, as a simulator pays it, the same numbers
    m0, m1 = no_start.metric(errors[:1]), no_start.metric(errors[1:])
    stepped = [no_start(m0, None, None)[0], no_start(m1, m0, moves[1:] - moves[:1])[0]]
    np.testing.assert_allclose(stepped, no_start.episode(errors, moves), rtol=1e-15)
    # the example file's reward is the CSTR's: the first numbers again
    described = load_description(EXAMPLE).reward_function
    np.testing.assert_allclose(described.episode(errors, np.zeros((2, 2))), reward, rtol=1e-15)


def test_defaults_come_from_the_base_plant_and_the_file(raw) -> None:
    data = described(raw, control__w_ae=123.0)
    data["critic"] = {"n_estimators": 77}
    data["profiles"] = {"quick": {"critic": {"max_depth": 3}}}
    plant = parse_description(data, "t.toml").definition()
    critic = load_config(CriticConfig, plant, "critic")
    poly = load_config(CriticConfig, POLY, "critic")
    assert critic.n_estimators == 77 and critic.learning_rate == poly.learning_rate
    assert load_config(CriticConfig, plant, "critic", profile="quick").max_depth == 3
    small = load_config(CriticConfig, plant, "critic", profile="small")  # the base's
    assert (
        small.n_estimators
        == load_config(CriticConfig, POLY, "critic", profile="small").n_estimators
    )
    control = load_config(ControlConfig, plant, "control")
    assert control.w_ae == 123.0
    assert control.corridor == () and control.initial_action == ()  # plant-shaped: not inherited
    # the file's defaults belong to that definition only
    example = load_description(EXAMPLE).definition()
    assert load_config(CriticConfig, example, "critic").n_estimators == poly.n_estimators


def test_a_described_plant_resolves_by_path_and_stored_name_but_has_no_simulator(
    tmp_path,
) -> None:
    description = load_description(EXAMPLE)
    plant = resolve_plant(str(EXAMPLE))
    assert plant.spec == description.spec() and plant.id == "r101-reactor"
    assert plant.loops == description.loop_rule and plant.reward == description.reward_function
    assert isinstance(plant.loop_features(), LoopFeatures)
    assert "r101-reactor" not in REGISTRY  # resolving registers nothing
    with pytest.raises(PlantError, match="unknown plant 'r101-reactor'"):
        get_plant("r101-reactor")
    assert resolve_plant("poly") is POLY and resolve_description("poly", None) is None
    assert get_plant("poly").id == "polymerization-cstr"  # built-ins unchanged
    assert not plant.has_simulator
    with pytest.raises(PlantError, match="no simulator"):
        plant.make_simulator()
    # by name: the description kept with the newest dataset of an imported plant
    root = tmp_path / "store"
    with pytest.raises(PlantError, match=r"unknown plant 'r101-reactor'.*import-data"):
        resolve_plant("r101-reactor", root)
    store = ArtifactStore(root)
    with store.create("dataset", "r101-reactor") as writer:
        (writer.path / "data.bin").write_bytes(b"")
        writer.extra[DESCRIPTION_KEY] = description.to_dict()
    stored = resolve_plant("r101-reactor", root)
    assert stored.spec == plant.spec and stored.loops == plant.loops
    assert description_from_manifest(
        writer.artifact.extra, writer.artifact.id
    ) == parse_description(description.to_dict(), writer.artifact.id)
    with pytest.raises(PlantError, match=r"unknown plant 'nope'.*import-data"):
        resolve_plant("nope", root)
    with pytest.raises(PlantError, match="does not exist"):
        resolve_plant("missing.toml")


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"plant__name": "poly"}, "built-in plant"),
        ({"plant__name": "Bad Name"}, "kebab-case"),
        ({"plant__dt_seconds": None}, "'dt_seconds' in \\[plant\\] is required"),
        ({"plant__colour": "red"}, "unknown key 'colour' in \\[plant\\]"),
        ({"signal5__low": None}, "'low' in \\[signal 'u_I'\\].*required"),
        ({"signal3__setpoint": None}, "'setpoint' in \\[signal 'P'\\] is required"),
        ({"signal0__setpoint": 1.0}, "only for controlled"),
        ({"signal5__paired_with": "M"}, "not a controlled signal"),
        ({"signal4__scale": -1.0}, "'scale' in \\[signal 'T'\\] must be positive"),
        ({"signal4__role": "controller"}, "'role' in \\[signal 'T'\\] must be one of"),
        ({"reward__form": "column"}, "'column' in \\[reward\\] is required"),
        ({"integrators__hold": "sometimes"}, "'hold' in \\[integrators\\]"),
        ({"signal1__tag": "R101_AI_MONOMER.PV"}, "share the tag"),
    ],
)
def test_bad_descriptions_are_one_line_errors(raw, changes, message) -> None:
    with pytest.raises(PlantError, match=message) as info:
        parse_description(described(raw, **changes), "plant.toml")
    assert "\n" not in str(info.value) and str(info.value).startswith("plant.toml")


def test_description_round_trips_through_its_dict() -> None:
    description = load_description(EXAMPLE)
    again = parse_description(description.to_dict(), "stored")
    assert again.spec() == description.spec()
    assert again.config_tables() == description.config_tables()
