"""``hoflon stress`` end to end on the toy store: same perturbed episodes, one artifact, errors."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from hoflon_cli.store import ArtifactStore

ARGS = ("--episodes", "2", "--steps", "10", "--profile", "small")


def _stress(cli, store, *extra: str, ok: bool = True):
    return cli(store, "stress", "--plant", "paper", *ARGS, *extra, ok=ok, json=ok)


def test_every_strategy_meets_the_same_perturbed_episodes(store, cli) -> None:
    data = cli.json_out(_stress(cli, store, "--level", "hard", "--supervised", "--keep-steps"))
    art = ArtifactStore(store).resolve(data["artifact"])
    episodes = pd.read_parquet(art.path / "episodes.parquet")
    strategies = ["hoflon", "iql", "pi", "oracle", "hoflon-supervised"]
    assert list(episodes["strategy"].unique()) == strategies
    draws = [c for c in episodes.columns if c.startswith(("param_", "bias_", "stuck_"))]
    assert "param_gain_U1" in draws and "bias_Y1" in draws
    for _, group in episodes.groupby("run_id"):  # one perturbed plant per episode
        assert (group[draws].nunique() == 1).all()
    assert episodes.groupby("strategy").size().tolist() == [2] * 5
    summary = json.loads((art.path / "summary.json").read_text())
    assert set(summary["strategies"]) == set(strategies)
    supervised = summary["strategies"]["hoflon-supervised"]
    assert 0.0 <= supervised["fallback"]["share"] <= 1.0
    steps = pd.read_parquet(art.path / "steps.parquet")
    assert {"seen_Y1", "violation", "strategy"} <= set(steps.columns)
    assert summary["level"]["name"] == "hard"


def test_the_same_seed_gives_the_same_stress_artifact(store, cli) -> None:
    first = cli.json_out(_stress(cli, store, "--policies", "pi,iql", "--level", "medium"))
    second = cli.json_out(_stress(cli, store, "--policies", "pi,iql", "--level", "medium"))
    other = cli.json_out(
        _stress(cli, store, "--policies", "pi,iql", "--level", "medium", "--seed", "1")
    )
    paths = [Path(d["path"]) / "episodes.parquet" for d in (first, second, other)]
    assert paths[0].read_bytes() == paths[1].read_bytes()
    assert paths[0].read_bytes() != paths[2].read_bytes()
    assert first["summary"] == second["summary"]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (("--level", "extreme"), "unknown stress level 'extreme'"),
        (("--policies", "hoflon,mpc"), "unknown strategy 'mpc'"),
        (("--policies", "pi,pi"), "each strategy once"),
        (("--episodes", "0"), "--episodes must be at least 1"),
    ],
)
def test_bad_input_is_one_line_and_stores_nothing(store, cli, extra, message) -> None:
    before = len(ArtifactStore(store).list(kind="stress"))
    result = _stress(cli, store, *extra, ok=False)
    assert result.exit_code != 0
    assert message in result.output
    assert "Traceback" not in result.output
    assert len(ArtifactStore(store).list(kind="stress")) == before


def test_a_level_file_with_an_unknown_key_stores_nothing(store, cli, tmp_path: Path) -> None:
    level = tmp_path / "mine.toml"
    level.write_text("[perturbations]\nparameters = 0.1\nsensor_noise = 0.2\n", encoding="utf-8")
    result = _stress(cli, store, "--level", str(level), ok=False)
    assert result.exit_code != 0
    assert "unknown perturbation 'sensor_noise'" in result.output
    assert ArtifactStore(store).list(kind="stress") == []
    level.write_text("[perturbations]\nparameters = 0.1\n", encoding="utf-8")
    data = cli.json_out(_stress(cli, store, "--level", str(level), "--policies", "pi"))
    assert data["summary"]["level"]["name"] == "mine"


def test_the_report_shows_the_newest_stress_run_of_each_level(store, cli) -> None:
    _stress(cli, store, "--level", "easy", "--policies", "pi,iql")
    _stress(cli, store, "--level", "medium", "--policies", "pi")
    newest = cli.json_out(_stress(cli, store, "--level", "medium", "--policies", "pi,iql"))
    cli(store, "control", "--plant", "paper", "--policy", "pi", *ARGS)
    data = cli.json_out(cli(store, "report", "--plant", "paper", json=True))
    art = ArtifactStore(store).resolve(data["artifact"])
    summary = json.loads((art.path / "summary.json").read_text())
    levels = [entry["level"] for entry in summary["robustness"]]
    assert levels == ["easy", "medium"]
    assert summary["robustness"][1]["artifact"] == newest["artifact"]
    assert {"wins_over_pi", "median_minus_pi"} <= set(summary["robustness"][1]["strategies"]["iql"])
    assert "robustness.png" in art.files
    text = (art.path / "report.md").read_text()
    assert "## Robustness" in text and "### Level medium" in text
    assert newest["artifact"] in art.parents


def test_loss_causes_name_the_perturbation_the_losing_episodes_share() -> None:
    from hoflon_cli.jobs.stress import describe_losses, loss_causes

    rows = []
    for run in range(10):
        hot = run < 3  # episodes 0-2: a large gain drift, where HOFLON loses
        for strategy, reward in (("pi", 100.0), ("hoflon", 80.0 if hot else 150.0)):
            rows.append(
                {
                    "strategy": strategy, "run_id": run, "status": "ok",
                    "cumulative_reward": reward, "param_gain_U1": 1.25 if hot else 1.0,
                    "bias_Y1": 0.01 * (run % 2), "range_loss_actuator": "U1",
                }
            )  # fmt: skip
        rows.append(
            {
                "strategy": "hoflon-supervised", "run_id": run, "status": "ok",
                "cumulative_reward": 100.0, "fallback_share": 0.5 if hot else 0.0,
                "fallback_reasons": json.dumps({"far-off": 3} if hot else {}),
            }
        )  # fmt: skip
    losses = loss_causes(pd.DataFrame(rows))
    assert losses["losing_episodes"] == [0, 1, 2]
    assert losses["loss_median"] == 20.0
    assert losses["perturbations"][0]["column"] == "param_gain_U1"
    assert losses["perturbations"][0]["shift_in_std"] > 1.0
    assert losses["supervised_on_losing"]["far_off_fired"] == 1.0
    assert "3 of 10 episodes" in describe_losses(losses)
