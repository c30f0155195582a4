"""Rollout engine and dataset generator: row timing, batch invariance, jobs independence."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.data.generate import (
    generate_dataset,
    run_generators,
    simulate_episode,
    simulate_trajectories,
)
from hoflon_cli.data.io import PLAIN_SCHEMA_VERSION
from hoflon_cli.data.rollout import run_episodes, simulator_for
from hoflon_cli.errors import ConfigError, PlantError
from hoflon_cli.plants import PAPER, POLY
from hoflon_cli.plants.description import load_description
from hoflon_cli.plants.poly import PolyCSTR
from hoflon_cli.plants.registry import get_plant
from hoflon_cli.policies import PIPolicy

N_STEPS = {"poly": 12, "paper": 30}
NAMES = tuple(N_STEPS)
EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "historian_plant.toml"


@pytest.mark.parametrize("name", NAMES)
def test_frame_schema_and_row_timing(name):
    spec = get_plant(name).spec
    n_steps = N_STEPS[name]
    ds = generate_dataset(get_plant(name), 3, seed=4, n_steps=n_steps)
    frame = ds.frame
    assert tuple(frame.columns) == spec.columns
    assert len(frame) == 3 * n_steps
    assert frame["run_id"].dtype == np.int64 and frame["step"].dtype == np.int64
    assert all(frame[c].dtype == np.float64 for c in spec.columns if c not in ("run_id", "step"))
    assert np.isfinite(frame.drop(columns=["run_id", "step"]).to_numpy()).all()
    np.testing.assert_array_equal(frame["step"], np.tile(np.arange(n_steps), 3))
    np.testing.assert_array_equal(frame["run_id"], np.repeat(np.arange(3), n_steps))
    np.testing.assert_allclose(frame["time_min"], spec.time_min(frame["step"]))
    assert frame["time_min"].iloc[0] == spec.dt_seconds / 60

    # errors from this row's measurement; reward from this and the previous row
    for _run, g in frame.groupby("run_id"):
        obs = g[list(spec.tracked)].to_numpy()
        err = g[list(spec.errors)].to_numpy()
        np.testing.assert_array_equal(err, np.asarray(spec.setpoint) - obs)
        metric = (err**2).sum(axis=1)
        if name == "poly":
            prev = np.concatenate([[1.0], metric[:-1]])
            expected = 50 * (-metric + np.exp(-metric / 0.05**2)) + 5000 * (prev - metric)
        else:
            np.testing.assert_allclose(g["err_metric"], metric, rtol=1e-13)
            progress = np.concatenate([[0.0], metric[:-1] - metric[1:]])
            expected = 10 * (-metric + np.exp(-metric / 0.2**2)) + progress
        np.testing.assert_allclose(g["reward"], expected, rtol=1e-10, atol=1e-9)
        lo, hi = spec.action_low, spec.action_high
        acts = g[list(spec.action_names)].to_numpy()
        assert ((acts >= lo) & (acts <= hi)).all()


def test_poly_integrators_are_after_the_step_update():
    frame = generate_dataset(POLY, 1, seed=0, n_steps=10).frame
    # u_I saturates at the start, so int_err_P is held; int_err_T advances by err_T * 1.8
    unsaturated = (frame["u_Tc"] > 0) & (frame["u_Tc"] < 1)
    assert unsaturated.all()
    np.testing.assert_allclose(frame["int_err_T"], np.cumsum(frame["err_T"] * 1800.0) / 1000.0)
    assert frame["int_err_T"].iloc[0] == frame["err_T"].iloc[0] * 1800.0 / 1000.0
    assert frame["u_I"].iloc[0] == 1.0 and frame["int_err_P"].iloc[0] == 0.0


@pytest.mark.parametrize("name", NAMES)
def test_batch_versus_single_is_bit_identical(name):
    plant, n_steps = get_plant(name), N_STEPS[name]
    batch = run_episodes(name, PIPolicy(plant), run_generators(2, 4), n_steps=n_steps)
    for r in (0, 3):
        rng = run_generators(2, 4)[r]
        single = run_episodes(plant, PIPolicy(plant), [rng], n_steps=n_steps)
        for field in ("observations", "errors", "integrators", "actions", "rewards", "states"):
            np.testing.assert_array_equal(getattr(single, field)[0], getattr(batch, field)[r])
    sim = plant.make_simulator(n_steps=n_steps)  # a simulator instance runs the same episodes
    pair = run_episodes(sim, PIPolicy(plant), run_generators(2, 4)[1:3])
    np.testing.assert_array_equal(pair.rewards, batch.rewards[1:3])


def test_simulator_for():
    sim = simulator_for(POLY, n_steps=7, plant_params={"ua": 500.0})
    assert isinstance(sim, PolyCSTR) and sim.n_steps == 7 and sim.params.ua == 500.0
    assert simulator_for("paper").n_steps == PAPER.spec.n_steps
    assert simulator_for(sim) is sim and simulator_for(sim, n_steps=7) is sim
    shorter = simulator_for(sim, n_steps=3)  # a copy: the instance keeps its horizon
    assert shorter is not sim and shorter.n_steps == 3 and sim.n_steps == 7
    with pytest.raises(PlantError, match="cannot be combined with a plant instance"):
        simulator_for(sim, plant_params={"ua": 1.0})
    with pytest.raises(PlantError, match="n_steps must be at least 1"):
        simulator_for(sim, n_steps=0)
    with pytest.raises(PlantError, match="no simulator"):
        simulator_for(load_description(EXAMPLE).definition())


@pytest.mark.parametrize("name", NAMES)
def test_jobs_and_chunks_do_not_change_the_dataset(name):
    kwargs = dict(seed=3, n_steps=N_STEPS[name])
    one = generate_dataset(name, 5, jobs=1, **kwargs)
    two = generate_dataset(name, 5, jobs=2, **kwargs)
    chunked = generate_dataset(name, 5, jobs=1, n_chunks=3, **kwargs)
    pd.testing.assert_frame_equal(one.frame, two.frame, check_exact=True)
    pd.testing.assert_frame_equal(one.frame, chunked.frame, check_exact=True)
    assert one.metadata == two.metadata


def test_metadata_and_progress():
    seen: list[int] = []
    ds = generate_dataset(PAPER, 4, seed=7, n_steps=5, n_chunks=2, progress=seen.append)
    assert seen == [2, 2]
    md = ds.metadata
    assert md["plant_id"] == "paper-machine" and md["plant"]["id"] == "paper-machine"
    assert md["root_seed"] == 7 and md["n_runs"] == 4 and md["n_steps"] == 5
    assert md["run_seeds"][3] == {"entropy": 7, "spawn_key": [3]}
    assert md["policy"] == "pi" and len(md["policy_params"]) == 4
    assert set(md["policy_params"][0]) == {f"K{t}{i}" for t in "pi" for i in range(1, 5)}
    assert md["schema_version"] == PLAIN_SCHEMA_VERSION == 1 and "hoflon_version" in md
    assert md["plant_version"] == PAPER.spec.version and md["plant_params"]["alpha"] == 10.0
    import json

    json.dumps(md)  # JSON-able


def test_different_seeds_differ_and_base_gains_are_fixed():
    a = generate_dataset(PAPER, 2, seed=0, n_steps=5).frame
    b = generate_dataset(PAPER, 2, seed=1, n_steps=5).frame
    assert not a["Y1"].equals(b["Y1"])
    base = generate_dataset(POLY, 2, seed=0, n_steps=3, randomize_gains=False)
    assert base.metadata["policy"] == "pi-base-gains"
    assert base.metadata["policy_params"][0] == {
        "Kp_P": 2.08, "Ki_P": 1.6e-4, "Kp_T": 0.024, "Ki_T": 7.6e-5,
    }  # fmt: skip


def test_simulate_episode_variants():
    ep = simulate_episode(PAPER, seed=5, n_steps=8)
    run0 = generate_dataset(PAPER, 3, seed=5, n_steps=8).frame.query("run_id == 0")
    pd.testing.assert_frame_equal(ep, run0.reset_index(drop=True), check_exact=True)
    const = simulate_trajectories(POLY, policy="constant", action=[0.5, 0.5], n_steps=3)
    np.testing.assert_array_equal(const.actions[0], [[0.5, 0.5]] * 3)
    base = simulate_trajectories("poly", policy="pi-base", n_steps=3)
    assert base.policy_params[0]["Kp_P"] == 2.08
    assert const.cumulative_reward.shape == (1,) and base.rmse.shape == (1, 2)
    with pytest.raises(ConfigError, match="needs an action"):
        simulate_episode(POLY, policy="constant")
    with pytest.raises(ConfigError, match="only be given with the constant policy"):
        simulate_episode(POLY, policy="pi", action=[0.5, 0.5])
    with pytest.raises(ConfigError, match="unknown policy"):
        simulate_episode(POLY, policy="mpc")


def test_argument_errors():
    with pytest.raises(ConfigError, match="runs must be an integer >= 1"):
        generate_dataset(POLY, 0)
    with pytest.raises(ConfigError, match="jobs"):
        generate_dataset(POLY, 2, jobs=0)
    with pytest.raises(PlantError, match="unknown plant"):
        generate_dataset("reactor", 2)
    with pytest.raises(PlantError, match="n_steps must be at least 1"):
        generate_dataset(PAPER, 2, n_steps=0)
    with pytest.raises(PlantError, match="no simulator"):
        generate_dataset(load_description(EXAMPLE).definition(), 2)
