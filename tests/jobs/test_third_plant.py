"""A third plant, defined in this one file, through every command (docs/architecture.md).

The plant is a first-order-lag tank: the level deviation x (m) from its nominal 1 m follows the
inlet valve u (0–100 %, nominal 50 %) with a pole at 0.9 per 60 s step::

    x_{k+1} = 0.9 x_k + 0.002 (u_k − 50)          (steady-state gain 0.02 m per %)
    y_k     = x_k + noise,  noise ~ N(0, 0.005²)   (scaled: relative deviation from 1 m)

The grade change raises the level to 1.5 m (scaled set-point 0.5); the reward is the common
progress-proximity reward; the history is a detuned PI loop. Nothing outside this file knows
the tank: it is registered for the test and taken through generate-data, the three trainers,
control with every strategy (the oracle uses the linear model) and report, with the real
commands.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from hoflon_cli.plants.base import Plant, PlantSpec, Signal, params_from_dict
from hoflon_cli.plants.definition import (
    LinearStateSpace,
    PIBehaviour,
    PlantDefinition,
    ReferenceTable,
)
from hoflon_cli.plants.loops import LoopRule
from hoflon_cli.plants.registry import REGISTRY
from hoflon_cli.plants.reward import ProgressProximityReward

TANK_SPEC = PlantSpec(
    id="lag-tank",
    short="tank",
    version=1,
    title="First-order-lag tank level change",
    n_steps=40,
    dt_seconds=60.0,
    observations=(Signal("L", "m", "tank level", scale=1.0, offset=1.0),),
    actions=(Signal("u_valve", "%", "inlet valve", scale=50.0, offset=50.0, low=-1.0, high=1.0),),
    errors=("e_L",),
    tracked=("L",),
    setpoint=(0.5,),
    integrators=("int_L",),
    columns=("run_id", "step", "time_min", "L", "e_L", "int_L", "u_valve", "reward"),
    critic_features=("L", "e_L", "int_L", "u_valve"),
    aae_features=("L", "e_L", "u_valve"),
    aae_features_with_integrators=("L", "e_L", "int_L", "u_valve"),
    state_features=("L", "e_L", "int_L"),
    derived=(
        Signal("e_L", "m", "level error (set-point minus measurement)"),
        Signal("int_L", "-", "integrated level error"),
        Signal("reward", "-", "reward r_k"),
    ),
)


@dataclass(frozen=True)
class TankParams:
    """The tank's pole, input gain and measurement noise."""

    pole: float = 0.9
    gain: float = 0.002
    """m of level per % of valve per step."""
    noise: float = 0.005


class Tank(Plant):
    """The lag tank (module docstring)."""

    spec = TANK_SPEC

    def __init__(self, params: TankParams | None = None, *, n_steps: int | None = None) -> None:
        super().__init__(params or TankParams(), n_steps=n_steps)

    @classmethod
    def from_dict(cls, values: dict | None = None, *, n_steps: int | None = None) -> Tank:
        return cls(params_from_dict(TankParams, "tank", values), n_steps=n_steps)

    def initial_state(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        return np.stack([rng.uniform(-0.05, 0.05, 1) for rng in rngs])

    def measure(self, x: np.ndarray, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        return x + np.stack([self.params.noise * rng.standard_normal(1) for rng in rngs])

    def transition(self, x: np.ndarray, actions: np.ndarray) -> np.ndarray:
        valve = 50.0 + 50.0 * actions  # % open
        return self.params.pole * x + self.params.gain * (valve - 50.0)

    @property
    def reward_function(self) -> ProgressProximityReward:
        return ProgressProximityReward(alpha=10.0, sigma=0.2, beta=1.0)


def _tables() -> dict[str, Any]:
    tiny_trees = {"n_estimators": 20, "max_depth": 3, "learning_rate": 0.3}
    return {
        "critic": {"n_estimators": 40, "max_depth": 4, "learning_rate": 0.2, "holdout_runs": 2},
        "aae": {"epochs": 5, "learning_rate": 1e-3, "disc_learning_rate": 1e-3, "batch_size": 64,
                "holdout_runs": 2, "phi_space": "scaled"},
        "iql": {"n_outer": 1, "n_irls": 1, "holdout_runs": 2, "gamma": 0.9, "tau": 0.8,
                "q": tiny_trees, "v": tiny_trees, "policy": tiny_trees},
        "control": {"w_q": 1.0, "w_ae": 1.0, "w_du": 0.1, "phi_space": "scaled",
                    "initial_action": [0.0],
                    "batched": {"global_points": 8, "cloud_points": 4, "refine_rounds": 1,
                                "refine_starts": 1, "polish_rounds": 2}},
        "oracle": {"max_iter": 50, "max_iter_cold": 200, "initial_plan": [0.0]},
        "profiles": {"small": {}},
    }  # fmt: skip


def _linear_model(plant: Plant) -> LinearStateSpace:
    p = plant.params
    return LinearStateSpace(
        a=np.array([[p.pole]]), b=np.array([[p.gain]]), c=np.array([[1.0]]),
        u_min=np.array([0.0]), u_max=np.array([100.0]), u_nominal=np.array([50.0]),
        y_nominal=np.array([1.0]),
    )  # fmt: skip


TANK = PlantDefinition(
    spec=TANK_SPEC,
    loops=LoopRule(loop_map=(0,), increment=1.0, divisor=1.0, hold="on-bound"),
    reward=Tank().reward_function,
    simulator=Tank.from_dict,
    behaviour=PIBehaviour(
        law="conditional-integration",
        gain_names=("Kp", "Ki"),
        kp=(1.5,),
        ki=(0.15,),
        kp_bands=((0.3, 1.0),),
        ki_bands=((0.3, 1.0),),
        draw_order="interleaved",
        bias=(0.0,),
    ),
    config_tables=_tables,
    oracle_model=_linear_model,
    reference=ReferenceTable(),
    aliases=("tank",),
)


@pytest.fixture
def tank() -> Any:
    REGISTRY.register(TANK)
    yield TANK
    REGISTRY.unregister(TANK.id)


def test_the_tank_meets_the_plant_contract(tank) -> None:
    from hoflon_cli.plants.check import check_plant

    check_plant(tank)


def test_a_plant_defined_in_one_file_runs_through_every_command(tank, cli, tmp_path) -> None:
    store = tmp_path / "store"
    data = cli.json_out(cli(store, "generate-data", "--plant", "tank", "--runs", "8", json=True))
    assert data["artifact"] == "lag-tank/dataset/v1" and data["rows"] == 8 * 40
    for kind in ("critic", "aae", "iql"):
        cli(store, f"train-{kind}", "--plant", "tank")
    rewards = {}
    for strategy in ("pi", "iql", "hoflon", "oracle"):
        result = cli(
            store, "control", "--plant", "lag-tank", "--policy", strategy, "--episodes", "3",
            json=True,
        )  # fmt: skip
        metrics = cli.json_out(result)["metrics"]
        assert metrics["n_episodes"] == 3 and metrics["n_not_ok"] == 0
        rewards[strategy] = metrics["cumulative_reward"]["mean"]
    # the oracle plans with the true linear model: nothing beats it on the same episodes
    assert rewards["oracle"] >= max(rewards["pi"], rewards["iql"], rewards["hoflon"])
    summary = cli.json_out(cli(store, "report", "--plant", "tank", json=True))
    assert {row["strategy"] for row in summary["table"]} == {
        "historical", "pi", "iql", "hoflon", "oracle",
    }  # fmt: skip
    assert summary["paper"]["rows"] == []  # no paper reports numbers for the tank
