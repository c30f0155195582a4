"""The report's "robustness of the result": spread and failed episodes, worked by hand.

Per-episode frames are written directly (a reward per episode, every other metric 0.1), so every
number below is checked against arithmetic done in the test, not against the package.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.data.io import DATASET_FILE, write_dataset
from hoflon_cli.errors import PlantError
from hoflon_cli.evaluate.metrics import REWARD, metric_columns
from hoflon_cli.jobs.report import report as make_report
from hoflon_cli.plants import PAPER, POLY, FailureRule
from hoflon_cli.report.document import render_markdown
from hoflon_cli.report.result_robustness import (
    StrategyEpisodes,
    count_failed,
    episode_spread,
    result_cells,
    result_robustness,
)
from hoflon_cli.report.tables import markdown_table
from hoflon_cli.store import ArtifactStore

NAN = float("nan")


def episodes(spec, rewards, run_ids=None) -> pd.DataFrame:
    """One row per episode: the given cumulative rewards, every other metric 0.1."""
    frame = pd.DataFrame({"run_id": run_ids if run_ids is not None else range(len(rewards))})
    for column in metric_columns(spec):
        frame[column] = 0.1
    frame[REWARD] = np.asarray(rewards, dtype=float)
    return frame


def group(spec, key, strategy, rewards, seed=0) -> StrategyEpisodes:
    label = {"historical": "Historical", "pi": "PI closed-loop", "hoflon": "HOFLON"}[strategy]
    return StrategyEpisodes(key, strategy, label, key, episodes(spec, rewards), seed)


# ----------------------------------------------------------------------------- by hand


def test_spread_worked_by_hand_and_the_threshold_tie_does_not_fail() -> None:
    spec = POLY.spec
    # run 1 ties the 6000 threshold (not failed), run 2 is just below (failed), run 4 is NaN
    frame = episodes(spec, [7000.0, 6000.0, 5999.5, 9000.0, NAN], run_ids=[10, 11, 12, 13, 14])
    spread = episode_spread(frame, spec)
    assert spread["n_episodes"] == 5 and spread["n_non_finite"] == 1
    assert spread["mean"] == pytest.approx((7000.0 + 6000.0 + 5999.5 + 9000.0) / 4)
    assert spread["median"] == pytest.approx((6000.0 + 7000.0) / 2)  # two middle ones of four
    assert spread["lowest"] == {"run_id": 12, REWARD: 5999.5}
    assert spread["highest"] == {"run_id": 13, REWARD: 9000.0}
    assert count_failed(frame, spec, 6000.0) == 2  # 5999.5 and the NaN episode
    assert count_failed(frame, spec, 5999.5) == 1  # the tie again: only the NaN episode


def test_an_episode_with_any_non_finite_metric_counts_as_failed() -> None:
    spec = POLY.spec
    frame = episodes(spec, [8000.0, 8000.0])
    frame.loc[1, "rmse_err_P"] = np.inf  # a finite reward, but the episode is not finite
    spread = episode_spread(frame, spec)
    assert (spread["n_non_finite"], spread["mean"]) == (1, 8000.0)
    assert count_failed(frame, spec, 6000.0) == 1


def test_lowest_and_highest_ties_go_to_the_smaller_run() -> None:
    spread = episode_spread(episodes(POLY.spec, [5.0, 1.0, 5.0, 1.0], [3, 7, 2, 4]), POLY.spec)
    assert spread["lowest"]["run_id"] == 4 and spread["highest"]["run_id"] == 2


def test_poly_fixed_rule_over_every_row() -> None:
    spec = POLY.spec
    groups = [
        group(spec, "historical", "historical", [4000.0, 6000.0, 10000.0]),
        group(spec, "r/pi", "pi", [5999.0, 6001.0]),
        group(spec, "r/hoflon", "hoflon", [13000.0, NAN, 12000.0]),
    ]
    section = result_robustness(POLY.failure, groups, spec)
    assert section["threshold"]["value"] == 6000.0 and section["threshold"]["rule"] == "fixed"
    rows = {row["key"]: row for row in section["rows"]}
    assert rows["historical"]["failed"] == "1 / 3"  # 4000 (6000 itself is not a failure)
    assert rows["r/pi"]["failed"] == "1 / 2"
    assert rows["r/hoflon"]["failed"] == "1 / 3"  # the NaN episode
    assert rows["r/hoflon"]["mean"] == pytest.approx(12500.0)
    assert rows["r/hoflon"]["lowest"] == {"run_id": 2, REWARD: 12000.0}
    assert "below 6000.0 (the authors' threshold)" in section["caption"]
    assert "not finite" in section["caption"]
    headers, cells = result_cells(section)
    assert headers[-2:] == ["not finite", "failed"]
    assert cells[2] == ["HOFLON", "3", "12500.0", "12500.0", "12000.0 (run 2)",
                        "13000.0 (run 0)", "1", "1 / 3"]  # fmt: skip


def test_paper_rule_uses_the_median_of_the_pi_rollout() -> None:
    spec = PAPER.spec
    groups = [
        group(spec, "historical", "historical", [100.0, 900.0]),
        group(spec, "r/hoflon", "hoflon", [600.0, 599.0, 1000.0, 650.0]),
        group(spec, "r/pi", "pi", [500.0, 700.0, 650.0, 550.0]),  # median (550 + 650) / 2
    ]
    section = result_robustness(PAPER.failure, groups, spec)
    threshold = section["threshold"]
    assert threshold["value"] == pytest.approx(600.0) and threshold["reference"] == "r/pi"
    rows = {row["key"]: row for row in section["rows"]}
    assert rows["r/pi"]["median"] == pytest.approx(600.0)  # the threshold is the PI's median
    assert rows["r/hoflon"]["failed"] == "1 / 4"  # 599; 600 ties the threshold
    assert rows["r/pi"]["failed"] == "2 / 4"  # 500 and 550
    assert rows["historical"]["failed"] == "1 / 2"
    assert "below 600.0, the median reward of the PI closed-loop rollout r/pi" in section["caption"]
    assert section["warnings"] == []  # every rollout ran seed 0


def test_paper_rule_warns_when_a_rollout_ran_other_episodes_than_the_pi() -> None:
    spec = PAPER.spec
    groups = [group(spec, "r/pi", "pi", [1.0], seed=0), group(spec, "r/h", "hoflon", [2.0], 5)]
    section = result_robustness(PAPER.failure, groups, spec)
    assert section["warnings"] == [
        "r/h was evaluated with seed 5, the threshold's rollout r/pi with seed 0: their "
        "episodes differ"
    ]


def test_paper_rule_without_a_pi_rollout_is_marked_not_a_crash() -> None:
    spec = PAPER.spec
    groups = [
        group(spec, "historical", "historical", [100.0, 900.0]),
        group(spec, "r/hoflon", "hoflon", [600.0, 599.0]),
    ]
    section = result_robustness(PAPER.failure, groups, spec)
    assert section["threshold"]["value"] is None
    assert section["threshold"]["missing"] == "this report has no PI closed-loop rollout"
    assert all(row["n_failed"] is None and row["failed"] is None for row in section["rows"])
    assert "No episode is counted as failed" in section["caption"]
    headers, cells = result_cells(section)
    assert headers[-1] == "failed" and [row[-1] for row in cells] == ["—", "—"]
    # a PI rollout without one finite episode cannot give a median either
    groups.append(group(spec, "r/pi", "pi", [NAN]))
    section = result_robustness(PAPER.failure, groups, spec)
    assert (
        section["threshold"]["missing"] == "the PI closed-loop rollout r/pi has no finite episode"
    )


def test_a_plant_without_a_rule_has_no_failed_column() -> None:
    spec = POLY.spec
    section = result_robustness(None, [group(spec, "historical", "historical", [1.0, 2.0])], spec)
    assert section["threshold"] is None and section["rows"][0]["failed"] is None
    headers, cells = result_cells(section)
    assert headers == ["strategy", "episodes", "mean", "median", "lowest (run)", "highest (run)"]
    assert cells == [["Historical", "2", "1.5", "1.5", "1.0 (run 0)", "2.0 (run 1)"]]
    assert "defines no failure rule" in section["caption"]


def test_a_failure_rule_gives_exactly_one_threshold() -> None:
    with pytest.raises(PlantError, match="not both or neither"):
        FailureRule()
    with pytest.raises(PlantError, match="not both or neither"):
        FailureRule(below=1.0, below_median_of="pi")
    assert dataclasses.replace(PAPER, failure=None).failure is None


def test_every_grade_change_of_the_paper_machine_keeps_its_rule() -> None:
    assert PAPER.for_transition("C-F").failure == PAPER.failure


# -------------------------------------------------------------------------------- a report


def _dataset(store: ArtifactStore, plant, rewards: list[float]) -> str:
    """A dataset whose run i earns ``rewards[i]`` (all of it at its first step)."""
    spec = plant.spec
    n_steps = 4
    k = np.tile(np.arange(n_steps), len(rewards))
    frame = pd.DataFrame({"run_id": np.repeat(np.arange(len(rewards)), n_steps), "step": k})
    frame["time_min"] = spec.time_min(k).astype(float)
    for column in spec.columns:
        if column not in frame.columns:
            frame[column] = 0.0
    for signal in spec.actions:
        frame[signal.name] = 0.5 * (signal.low + signal.high)
    frame["reward"] = np.where(k == 0, np.repeat(rewards, n_steps), 0.0)
    with store.create("dataset", spec.id, config={"n_runs": len(rewards)}, seed=0) as w:
        write_dataset(frame[list(spec.columns)], {"plant": spec.id}, w.path / DATASET_FILE)
    return w.artifact.id


def _rollout(store: ArtifactStore, plant, strategy: str, dataset: str, rewards, seed=3) -> str:
    """A rollout known by its episodes.parquet only."""
    frame = episodes(plant.spec, rewards)
    frame["status"] = ["ok" if np.isfinite(r) else "non-finite" for r in rewards]
    config = {"strategy": strategy, "seed": seed}
    extra = {"strategy": strategy, "artifacts": {"dataset": dataset}, "evaluation_seed": seed}
    with store.create("rollout", plant.id, config=config, seed=seed, parents=[dataset]) as w:
        frame.to_parquet(w.path / "episodes.parquet")
        w.extra.update(extra)
    return w.artifact.id


def test_a_poly_report_holds_the_table_in_every_output(tmp_path) -> None:
    store = ArtifactStore(tmp_path)
    dataset = _dataset(store, POLY, [5000.0, 6000.0, 8000.0])
    pi = _rollout(store, POLY, "pi", dataset, [5500.0, 7000.0])
    hoflon = _rollout(store, POLY, "hoflon", dataset, [13000.0, 12000.0, NAN])
    report = make_report(store, POLY)
    summary = json.loads(report.artifact.file("summary.json").read_text())
    section = summary["result_robustness"]
    rows = {row["key"]: row for row in section["rows"]}
    assert [row["label"] for row in section["rows"]] == ["Historical", "HOFLON", "PI closed-loop"]
    assert rows["historical"]["failed"] == "1 / 3" and rows["historical"]["median"] == 6000.0
    assert rows[pi]["failed"] == "1 / 2" and rows[pi]["lowest"] == {"run_id": 0, REWARD: 5500.0}
    assert rows[hoflon]["failed"] == "1 / 3" and rows[hoflon]["n_non_finite"] == 1
    assert report.artifact.metrics["failed_episodes"] == {"historical": 1, pi: 1, hoflon: 1}
    assert report.artifact.metrics["reward_median"][hoflon] == 12500.0
    markdown = report.markdown_path.read_text()
    expected = markdown_table(*result_cells(section))
    assert "## Robustness of the result (cumulative reward per episode)" in markdown
    assert expected in markdown and section["caption"] in markdown
    assert "| HOFLON | 3 | 12500.0 | 12500.0 | 12000.0 (run 1) | 13000.0 (run 0) | 1 | 1 / 3 |" in (
        markdown
    )
    html = report.html_path.read_text()
    assert "Robustness of the result" in html and "<td>1 / 3</td>" in html


def test_a_paper_report_without_pi_and_a_plant_without_a_rule_render(tmp_path) -> None:
    store = ArtifactStore(tmp_path / "paper")
    dataset = _dataset(store, PAPER, [400.0, 800.0])
    _rollout(store, PAPER, "hoflon", dataset, [1400.0, 1500.0])
    report = make_report(store, PAPER)
    section = report.summary["result_robustness"]
    assert section["threshold"]["missing"] == "this report has no PI closed-loop rollout"
    assert "failed_episodes" not in report.artifact.metrics
    assert section["caption"] in report.markdown_path.read_text()

    no_rule = dataclasses.replace(POLY, failure=None)
    store = ArtifactStore(tmp_path / "poly")
    dataset = _dataset(store, no_rule, [5000.0, 6000.0])
    _rollout(store, no_rule, "pi", dataset, [5500.0])
    report = make_report(store, no_rule)
    assert report.summary["result_robustness"]["threshold"] is None
    markdown = render_markdown(report.summary, no_rule.spec)
    table = markdown.split("## Robustness of the result")[1].split("\n\n")[1]
    assert table.splitlines()[0] == (
        "| strategy | episodes | mean | median | lowest (run) | highest (run) |"
    )


def test_a_paper_report_takes_the_pi_median_and_warns_of_other_episodes(tmp_path) -> None:
    store = ArtifactStore(tmp_path)
    dataset = _dataset(store, PAPER, [400.0, 800.0])
    pi = _rollout(store, PAPER, "pi", dataset, [500.0, 700.0, 650.0])  # median 650
    hoflon = _rollout(store, PAPER, "hoflon", dataset, [1400.0, 649.0, 650.0], seed=4)
    report = make_report(store, PAPER)
    section = report.summary["result_robustness"]
    assert section["threshold"]["value"] == 650.0 and section["threshold"]["reference"] == pi
    rows = {row["key"]: row for row in section["rows"]}
    assert (rows["historical"]["failed"], rows[hoflon]["failed"], rows[pi]["failed"]) == (
        "1 / 2",
        "1 / 3",
        "1 / 3",
    )
    assert report.artifact.metrics["failed_episodes"] == {"historical": 1, hoflon: 1, pi: 1}
    assert f"{hoflon} was evaluated with seed 4" in " ".join(report.summary["warnings"])
