"""Shadow mode: HOFLON's recommendation at every logged state, checked against the simulator."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from hoflon_cli.cli.main import app
from hoflon_cli.config import load_config
from hoflon_cli.control.config import ControlConfig
from hoflon_cli.control.controller import HoflonController
from hoflon_cli.data.generate import generate_dataset
from hoflon_cli.data.rollout import run_episodes
from hoflon_cli.errors import ConfigError, DatasetError
from hoflon_cli.learn.aae import AAEConfig, train_aae
from hoflon_cli.learn.critic import CriticConfig, train_critic
from hoflon_cli.plants.registry import get_plant_spec
from hoflon_cli.policies import PIPolicy
from hoflon_cli.policies.pi import AfterBehaviourDraws
from hoflon_cli.shadow import ShadowConfig, parse_runs, phi_threshold, shadow_replay

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
N_RUNS, SEED = 20, 3
runner = CliRunner()


@pytest.fixture(scope="module")
def trained():
    """20 PI start-ups of the CSTR and a critic + AAE trained on them (about 12 s)."""
    spec = get_plant_spec("poly")
    frame = generate_dataset(spec, N_RUNS, seed=SEED).frame
    critic_config = dataclasses.replace(
        load_config(CriticConfig, "poly", "critic"),
        n_estimators=300,
        max_depth=8,
        learning_rate=0.05,
    )
    aae_config = dataclasses.replace(
        load_config(AAEConfig, "poly", "aae"),
        epochs=60,
        learning_rate=1e-3,
        disc_learning_rate=1e-3,
    )
    critic, _ = train_critic(frame, spec, critic_config, 0)
    aae, _ = train_aae(frame, spec, aae_config, 0)
    control = load_config(ControlConfig, "poly", "control", profile="small")
    return spec, frame, critic, aae, control


def test_shadow_predicts_an_improvement_the_simulator_confirms(trained) -> None:
    spec, frame, critic, aae, control = trained
    runs = [N_RUNS - 3, N_RUNS - 2, N_RUNS - 1]
    result = shadow_replay(frame, spec, critic, aae, control, runs=runs)
    summary = result.summary
    assert summary["n_runs"] == 3 and summary["n_steps"] == 600
    assert summary["predicted_improvement"] > 0
    assert summary["q"]["fraction_improved"] > 0.5
    assert summary["phi"]["far_off_fraction"] < 0.25
    per_run = result.episodes.set_index("run_id")
    assert (per_run["q_gain_mean"] > 0).all()

    # the simulator's verdict: HOFLON in closed loop on exactly the logged runs' noise
    seeds = np.random.SeedSequence(SEED).spawn(N_RUNS)
    agent = AfterBehaviourDraws(HoflonController(spec, critic, aae, control), "poly")
    rollout = run_episodes(spec, agent, [np.random.default_rng(seeds[r]) for r in runs])
    hoflon = rollout.to_pandas(runs).groupby("run_id")["reward"].sum()
    logged = per_run["cumulative_reward"]
    assert (hoflon > logged).all(), pd.DataFrame({"logged": logged, "hoflon": hoflon})
    # the same generators replay the logged PI runs exactly: the comparison is like for like
    pi = PIPolicy.for_plant(spec)
    replay = run_episodes(spec, pi, [np.random.default_rng(seeds[r]) for r in runs])
    np.testing.assert_allclose(
        replay.to_pandas(runs).groupby("run_id")["reward"].sum(), logged, rtol=1e-12
    )


def test_shadow_starts_every_step_from_the_logged_state(trained) -> None:
    spec, frame, critic, aae, control = trained
    # only the move penalty counts: the best action is the logged previous action a_{k-1}
    stay = dataclasses.replace(control, w_q=0.0, w_ae=0.0, w_du=1.0)
    result = shadow_replay(frame, spec, critic, aae, stay, runs=[4])
    steps = result.steps
    recommended = steps[[f"{a}_recommended" for a in spec.action_names]].to_numpy()
    logged = steps[[f"{a}_logged" for a in spec.action_names]].to_numpy()
    np.testing.assert_allclose(recommended[1:], logged[:-1], atol=1e-12)
    np.testing.assert_allclose(recommended[0], control.initial_action, atol=1e-12)
    # the logged rows are scored as logged: Q̂ and φ_lat of the dataset rows themselves
    block = frame[frame["run_id"] == 4]
    np.testing.assert_allclose(steps["q_logged"], critic.predict(block[list(spec.critic_features)]))
    np.testing.assert_allclose(
        steps["phi_logged"],
        aae.reconstruction_error(block[list(spec.aae_features)].to_numpy(), "scaled"),
        rtol=1e-6,
    )
    np.testing.assert_allclose(
        steps["u_Tc_delta_phys"], 120.0 * (recommended[:, 1] - logged[:, 1]), atol=1e-9
    )


def test_far_off_threshold(trained) -> None:
    spec, frame, critic, aae, control = trained
    value, source = phi_threshold(aae, "scaled", ShadowConfig())
    assert value == aae.phi_stats_["scaled"]["p99"] and "99th percentile" in source
    assert (
        phi_threshold(aae, "raw", ShadowConfig(threshold_percentile=95))[0]
        == aae.phi_stats_["raw"]["p95"]
    )
    with pytest.raises(ConfigError, match="no 97th percentile"):
        phi_threshold(aae, "scaled", ShadowConfig(threshold_percentile=97))
    tiny = shadow_replay(frame, spec, critic, aae, control, ShadowConfig(threshold=1e-12), runs=[0])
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


def test_shadow_command_writes_a_shadow_artifact(tmp_path) -> None:
    store = tmp_path / "store"

    def hoflon(*args: str, ok: bool = True):
        result = runner.invoke(app, ["--store", str(store), "--json", *args])
        if ok:
            assert result.exit_code == 0, result.output
        return result

    hoflon("generate-data", "--plant", "poly", "--runs", "5", "--seed", "1")
    hoflon("train-critic", "--plant", "poly", "--profile", "small")
    hoflon("train-aae", "--plant", "poly", "--profile", "small")
    data = json.loads(
        hoflon("shadow", "--plant", "poly", "--runs", "3-4", "--profile", "small").stdout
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
    bad = hoflon("shadow", "--plant", "poly", "--runs", "7", ok=False)
    assert bad.exit_code != 0 and bad.stderr.strip().count("\n") == 0 and "no run 7" in bad.stderr
    plain = runner.invoke(
        app,
        ["--store", str(store), "shadow", "--plant", "poly", "--runs", "0", "--profile", "small"],
    )
    assert plain.exit_code == 0 and "far-off recommendations" in plain.stdout


def test_historian_example_runs_end_to_end(tmp_path) -> None:
    done = subprocess.run(
        [
            sys.executable,
            str(EXAMPLES / "historian_shadow.py"),
            "--small",
            "--workdir",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "predicted improvement is confirmed by the simulator" in done.stdout
    assert (tmp_path / "store" / "r101-reactor" / "shadow").is_dir()
