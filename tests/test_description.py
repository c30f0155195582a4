"""Plant descriptions: TOML -> PlantSpec, loop features, reward, defaults, --plant resolution."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from hoflon_cli.config import load_config
from hoflon_cli.control.config import ControlConfig
from hoflon_cli.errors import PlantError
from hoflon_cli.learn.critic import CriticConfig
from hoflon_cli.plants.description import (
    load_description,
    loop_features_for,
    parse_description,
    progress_proximity_reward,
    resolve_plant,
)
from hoflon_cli.plants.registry import get_plant_spec, make_plant, register_description
from hoflon_cli.policies import PolyPIPolicy

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "historian_plant.toml"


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
    poly = get_plant_spec("poly")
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
    ours = description.loop_features(3)
    pi = PolyPIPolicy(randomize=False)
    pi.reset([np.random.default_rng(i) for i in range(3)])
    rng = np.random.default_rng(0)
    for _ in range(20):
        obs = rng.uniform(0.0, 2.0, (3, 5))
        actions = pi.act(obs)
        errors = ours.errors(obs)
        ours.advance(errors, (actions <= 0.0) | (actions >= 1.0))
        np.testing.assert_array_equal(errors, pi.features.last_errors)
        np.testing.assert_allclose(ours.integrators, pi.features.integrators, rtol=0, atol=0)


def test_progress_proximity_reward_by_hand() -> None:
    errors = np.array([[0.1, 0.0], [0.05, 0.0]])
    reward = progress_proximity_reward(
        errors, np.zeros((2, 2)), alpha=50.0, sigma=0.05, beta=5000.0, initial_metric=1.0
    )
    # m0 = 0.01: 50(−0.01 + e^−4) + 5000(1 − 0.01); m1 = 0.0025: 50(−0.0025 + e^−1) + 5000·0.0075
    assert reward[0] == pytest.approx(50 * (-0.01 + np.exp(-4.0)) + 4950.0, abs=1e-9)
    assert reward[1] == pytest.approx(50 * (-0.0025 + np.exp(-1.0)) + 37.5, abs=1e-9)
    # no progress term at k = 0 without m_{−1}; move penalty λ·‖Δu‖² from k = 1
    no_start = progress_proximity_reward(
        errors, np.array([[0.0, 0.0], [0.5, 0.1]]), alpha=1.0, sigma=1.0, beta=2.0, move_penalty=3.0
    )
    assert no_start[0] == pytest.approx(-0.01 + np.exp(-0.01))
    assert no_start[1] == pytest.approx(-0.0025 + np.exp(-0.0025) + 2 * 0.0075 - 3 * 0.26)


def test_defaults_come_from_the_base_plant_and_the_file(raw) -> None:
    data = described(raw, control__w_ae=123.0)
    data["critic"] = {"n_estimators": 77}
    data["profiles"] = {"quick": {"critic": {"max_depth": 3}}}
    register_description(parse_description(data, "t.toml"))
    critic = load_config(CriticConfig, "r101-reactor", "critic")
    poly = load_config(CriticConfig, "poly", "critic")
    assert critic.n_estimators == 77 and critic.learning_rate == poly.learning_rate
    assert load_config(CriticConfig, "r101-reactor", "critic", profile="quick").max_depth == 3
    small = load_config(CriticConfig, "r101-reactor", "critic", profile="small")  # the base's
    assert (
        small.n_estimators
        == load_config(CriticConfig, "poly", "critic", profile="small").n_estimators
    )
    control = load_config(ControlConfig, "r101-reactor", "control")
    assert control.w_ae == 123.0
    assert control.corridor == () and control.initial_action == ()  # plant-shaped: not inherited
    register_description(load_description(EXAMPLE))


def test_a_described_plant_resolves_by_name_and_path_but_has_no_simulator() -> None:
    spec = resolve_plant(str(EXAMPLE))
    assert get_plant_spec("r101-reactor") == spec
    assert resolve_plant("r101-reactor") == spec
    assert type(loop_features_for(spec)).__name__ == "DescribedLoopFeatures"
    assert get_plant_spec("poly").id == "polymerization-cstr"  # built-ins unchanged
    with pytest.raises(PlantError, match="no simulator"):
        make_plant("r101-reactor")
    with pytest.raises(PlantError, match=r"unknown plant 'nope'.*import-data"):
        resolve_plant("nope")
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
