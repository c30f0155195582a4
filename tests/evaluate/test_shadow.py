"""Shadow mode: HOFLON's recommendation at every logged state, checked against the simulator.

The models are the toy store's poly critic and AAE (``small`` profile, 5 PI start-ups, seed 1).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.config import load_config
from hoflon_cli.control.config import ControlConfig
from hoflon_cli.control.controller import HoflonController
from hoflon_cli.data.rollout import run_episodes
from hoflon_cli.errors import ConfigError, DatasetError
from hoflon_cli.evaluate.shadow import ShadowConfig, parse_runs, phi_threshold, shadow_replay
from hoflon_cli.plants import POLY
from hoflon_cli.policies import PIPolicy
from hoflon_cli.policies.pi import AfterBehaviourDraws

SPEC = POLY.spec
N_RUNS, SEED = 5, 1  # the toy store's poly dataset (tests/conftest.py)


@pytest.fixture(scope="module")
def trained(toy):
    """The toy poly dataset, its critic and AAE, and the small-profile controller settings."""
    poly = toy["poly"]
    assert poly.frame["run_id"].nunique() == N_RUNS
    control = load_config(ControlConfig, POLY, "control", profile="small")
    assert control.exact_lines  # the shadow must run the controller's exact line searches too
    return poly.frame, poly.critic, poly.aae, control


def test_shadow_predicts_an_improvement_the_simulator_confirms(trained) -> None:
    frame, critic, aae, control = trained
    runs = [N_RUNS - 3, N_RUNS - 2, N_RUNS - 1]
    result = shadow_replay(frame, POLY, critic, aae, control, runs=runs)
    summary = result.summary
    assert summary["n_runs"] == 3 and summary["n_steps"] == 600
    assert summary["predicted_improvement"] > 0
    assert summary["q"]["fraction_improved"] > 0.5
    assert summary["phi"]["far_off_fraction"] < 0.25
    per_run = result.episodes.set_index("run_id")
    assert (per_run["q_gain_mean"] > 0).all()

    # the simulator's verdict: HOFLON in closed loop on exactly the logged runs' noise
    seeds = np.random.SeedSequence(SEED).spawn(N_RUNS)
    controller = HoflonController(POLY, critic, aae, control)
    agent = AfterBehaviourDraws(controller, POLY)
    rollout = run_episodes(POLY, agent, [np.random.default_rng(seeds[r]) for r in runs])
    closed = rollout.to_pandas(runs)
    hoflon = closed.groupby("run_id")["reward"].sum()
    logged = per_run["cumulative_reward"]
    assert (hoflon > logged).all(), pd.DataFrame({"logged": logged, "hoflon": hoflon})
    # the same generators replay the logged PI runs exactly: the comparison is like for like
    replay = run_episodes(POLY, PIPolicy(POLY), [np.random.default_rng(seeds[r]) for r in runs])
    np.testing.assert_allclose(
        replay.to_pandas(runs).groupby("run_id")["reward"].sum(), logged, rtol=1e-12
    )
    # at k = 0 the closed loop stands exactly in the logged state (same noise, I_{-1} = 0,
    # a_{-1} = the initial action): the shadow's recommendation is the controller's own action
    steps = result.steps
    first = steps[steps["step"] == 0].set_index("run_id").loc[runs]
    taken = closed[closed["step"] == 0].set_index("run_id").loc[runs]
    recommended = [f"{a}_recommended" for a in SPEC.action_names]
    np.testing.assert_allclose(
        first[recommended].to_numpy(), taken[list(SPEC.action_names)].to_numpy(), atol=1e-12
    )
    np.testing.assert_allclose(first["q_recommended"], controller.step_log[0]["q_hat"], rtol=1e-12)
    np.testing.assert_allclose(
        first["phi_recommended"], controller.step_log[0]["phi_lat"], rtol=1e-12
    )


def test_shadow_starts_every_step_from_the_logged_state(trained) -> None:
    frame, critic, aae, control = trained
    # only the move penalty counts: the best action is the logged previous action a_{k-1}
    stay = dataclasses.replace(control, w_q=0.0, w_ae=0.0, w_du=1.0)
    result = shadow_replay(frame, POLY, critic, aae, stay, runs=[4])
    steps = result.steps
    assert len(steps) == SPEC.n_steps and (steps["run_id"] == 4).all()
    recommended = steps[[f"{a}_recommended" for a in SPEC.action_names]].to_numpy()
    logged = steps[[f"{a}_logged" for a in SPEC.action_names]].to_numpy()
    np.testing.assert_allclose(recommended[1:], logged[:-1], atol=1e-12)
    np.testing.assert_allclose(recommended[0], control.initial_action, atol=1e-12)
    # the logged rows are scored as logged: Q̂ and φ_lat of the dataset rows themselves
    block = frame[frame["run_id"] == 4]
    np.testing.assert_allclose(steps["q_logged"], critic.predict(block[list(SPEC.critic_features)]))
    np.testing.assert_allclose(
        steps["phi_logged"],
        aae.reconstruction_error(block[list(SPEC.aae_features)].to_numpy(), "scaled"),
        rtol=1e-6,
    )
    np.testing.assert_allclose(
        steps["u_Tc_delta_phys"], 120.0 * (recommended[:, 1] - logged[:, 1]), atol=1e-9
    )


def test_far_off_threshold(trained) -> None:
    frame, critic, aae, control = trained
    value, source = phi_threshold(aae, "scaled", ShadowConfig())
    assert value == aae.phi_stats_["scaled"]["p99"] and "99th percentile" in source
    assert (
        phi_threshold(aae, "raw", ShadowConfig(threshold_percentile=95))[0]
        == aae.phi_stats_["raw"]["p95"]
    )
    with pytest.raises(ConfigError, match="no 97th percentile"):
        phi_threshold(aae, "scaled", ShadowConfig(threshold_percentile=97))
    tiny = shadow_replay(frame, POLY, critic, aae, control, ShadowConfig(threshold=1e-12), runs=[0])
    assert tiny.summary["phi"]["n_far_off"] == 200 and tiny.summary["predicted_improvement"] is None
    assert bool(tiny.steps["far_off"].all())


def test_parse_runs() -> None:
    assert parse_runs(None, [0, 1, 2, 3]) == [0, 1, 2, 3]
    assert parse_runs("0, 2-3", [0, 1, 2, 3]) == [0, 2, 3]
    assert parse_runs("last:2", [0, 1, 2, 3]) == [2, 3]
    with pytest.raises(DatasetError, match="no run 9"):
        parse_runs("9", [0, 1])
    with pytest.raises(DatasetError, match="expected run ids"):
        parse_runs("a-b", [0, 1])


def test_shadow_command_writes_a_shadow_artifact(store, cli) -> None:
    # the toy store's poly dataset v1 (5 runs) with its small-profile critic v1 and aae v1
    data = cli.json_out(
        cli(store, "shadow", "--plant", "poly", "--runs", "3-4", "--profile", "small", json=True)
    )
    assert data["artifact"] == "polymerization-cstr/shadow/v1"
    assert data["summary"]["n_steps"] == 400
    path = Path(data["path"])
    for name in ("steps.parquet", "episodes.parquet", "summary.json", *data["figures"]):
        assert (path / name).is_file(), name
    steps = pd.read_parquet(path / "steps.parquet")
    for column in ("u_I_delta_phys", "q_gain", "phi_recommended", "far_off"):
        assert column in steps.columns
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["kind"] == "shadow" and "polymerization-cstr/critic/v1" in manifest["parents"]
    bad = cli(store, "shadow", "--plant", "poly", "--runs", "7", ok=False, json=True)
    assert bad.exit_code != 0 and bad.stderr.strip().count("\n") == 0 and "no run 7" in bad.stderr
    plain = cli(store, "shadow", "--plant", "poly", "--runs", "0", "--profile", "small")
    assert plain.exit_code == 0 and "far-off recommendations" in plain.stdout
