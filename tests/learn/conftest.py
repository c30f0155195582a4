"""Fake plants and toy closed-loop datasets for the learners' own training tests.

The fake datasets have exactly the dataset columns of docs/method.md §2.5 / §3.5 and come from
a toy closed loop (stable linear plant, PI loops with per-run gains), so the learned models have
structure to find. Tests that only need *some* trained model use the session ``toy`` models of
``tests/conftest.py`` instead; these are for the tests of training itself (metrics, hold-out
splits, options, seeds, save/load round trips).

- ``fake_specs``: ``{"poly": FakeSpec, "paper": FakeSpec}`` (the PlantSpec attributes the
  learners read, plus what the generator needs);
- ``fake_frame(plant, n_runs, n_steps)``: a toy dataset of that fake plant (cached per session).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd
import pytest


@dataclass(frozen=True)
class FakeSpec:
    """The PlantSpec attributes the learners read, plus what the toy data generator needs."""

    id: str
    short: str
    observations: tuple[str, ...]
    errors: tuple[str, ...]
    tracked: tuple[str, ...]
    integrators: tuple[str, ...]
    actions: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]
    nominal: tuple[float, ...]
    loop_of_action: tuple[int, ...]  # which error drives each action
    extra: tuple[str, ...] = ()  # further logged columns (paper: err_metric)
    dt_min: float = 30.0

    @property
    def columns(self) -> tuple[str, ...]:
        return (
            ("run_id", "step", "time_min")
            + self.observations
            + self.errors
            + self.extra
            + self.integrators
            + self.actions
            + ("reward",)
        )

    @property
    def critic_features(self) -> tuple[str, ...]:
        return self.observations + self.errors + self.integrators + self.actions

    @property
    def state_features(self) -> tuple[str, ...]:
        return self.observations + self.errors + self.integrators

    @property
    def aae_features(self) -> tuple[str, ...]:
        if self.short == "poly":
            return self.observations + self.errors + self.actions
        return self.critic_features

    @property
    def aae_features_with_integrators(self) -> tuple[str, ...]:
        return self.critic_features

    @property
    def action_low(self) -> np.ndarray:
        return np.asarray(self.low)

    @property
    def action_high(self) -> np.ndarray:
        return np.asarray(self.high)


POLY = FakeSpec(
    id="polymerization-cstr",
    short="poly",
    observations=("M", "I", "R", "P", "T"),
    errors=("err_P", "err_T"),
    tracked=("P", "T"),
    integrators=("int_err_P", "int_err_T"),
    actions=("u_I", "u_Tc"),
    low=(0.0, 0.0),
    high=(1.0, 1.0),
    nominal=(0.3, 0.535),
    loop_of_action=(0, 1),
)

PAPER = FakeSpec(
    id="paper-machine",
    short="paper",
    observations=("Y1", "Y2", "Y3"),
    errors=("e1", "e2", "e3"),
    tracked=("Y1", "Y2", "Y3"),
    integrators=("int1", "int2", "int3", "int4"),
    actions=("U1", "U2", "U3", "U4"),
    low=(-1.0, -1.0, -1.0, -1.0),
    high=(1.0, 1.0, 1.0, 1.0),
    nominal=(0.0, 0.0, 0.0, 0.5),
    loop_of_action=(0, 1, 2, 0),
    extra=("err_metric",),
    dt_min=0.5,
)

SPECS = {"poly": POLY, "paper": PAPER}


def make_fake_dataset(
    spec: FakeSpec, n_runs: int = 8, n_steps: int = 40, seed: int = 0
) -> pd.DataFrame:
    """A toy closed-loop dataset with exactly ``spec.columns``, all runs in lockstep.

    Observations relax towards set-point 1 (tracked) driven by the actions through a fixed
    random gain matrix; each action is a clipped PI law on its loop's error with a per-run gain;
    the reward is −50·Σ e² plus a proximity bonus, as in the real plants' shape.
    """
    rng = np.random.default_rng(seed)
    n_obs, n_act = len(spec.observations), len(spec.actions)
    tracked = [spec.observations.index(name) for name in spec.tracked]
    gains = rng.uniform(0.3, 1.0, size=(n_runs, n_act))
    coupling = rng.normal(0.0, 0.3, size=(n_act, n_obs))
    for j, loop in enumerate(spec.loop_of_action):
        coupling[j, tracked[loop]] = 0.6
    y = rng.uniform(-0.2, 0.2, size=(n_runs, n_obs))
    integrator = np.zeros((n_runs, len(spec.integrators)))
    low, high, nominal = np.asarray(spec.low), np.asarray(spec.high), np.asarray(spec.nominal)
    blocks = []
    for k in range(n_steps):
        measured = y + rng.normal(0.0, 0.01, size=y.shape)
        errors = 1.0 - measured[:, tracked]
        loop_errors = errors[:, list(spec.loop_of_action)]
        integrator[:, :n_act] += 0.1 * loop_errors
        actions = np.clip(nominal + gains * (loop_errors + 0.2 * integrator[:, :n_act]), low, high)
        metric = (errors**2).sum(axis=1)
        reward = 50.0 * (-metric + np.exp(-metric / 0.05))
        block = {"run_id": np.arange(n_runs), "step": np.full(n_runs, k)}
        block["time_min"] = np.full(n_runs, (k + 1) * spec.dt_min)
        for i, name in enumerate(spec.observations):
            block[name] = measured[:, i]
        for i, name in enumerate(spec.errors):
            block[name] = errors[:, i]
        if spec.extra:
            block["err_metric"] = metric
        for i, name in enumerate(spec.integrators):
            block[name] = integrator[:, i].copy()
        for i, name in enumerate(spec.actions):
            block[name] = actions[:, i]
        block["reward"] = reward
        blocks.append(pd.DataFrame(block))
        y = 0.8 * y + 0.2 * (actions - nominal) @ coupling * 3.0 + 0.2 * 0.5
    frame = pd.concat(blocks).sort_values(["run_id", "step"], kind="stable")
    frame = frame.reset_index(drop=True)[list(spec.columns)]
    frame["run_id"] = frame["run_id"].astype(np.int64)
    frame["step"] = frame["step"].astype(np.int64)
    return frame


@pytest.fixture(scope="session")
def fake_specs() -> dict[str, FakeSpec]:
    """The two fake plants by short name."""
    return dict(SPECS)


@pytest.fixture(scope="session")
def fake_frame() -> Callable[..., pd.DataFrame]:
    """``fake_frame(plant, n_runs, n_steps)``: a toy dataset (seed 0), built once per session."""
    cache: dict[tuple[str, int, int], pd.DataFrame] = {}

    def make(plant: str, n_runs: int = 8, n_steps: int = 40) -> pd.DataFrame:
        key = (plant, n_runs, n_steps)
        if key not in cache:
            cache[key] = make_fake_dataset(SPECS[plant], n_runs=n_runs, n_steps=n_steps)
        return cache[key].copy()

    return make
