"""Grade changes through the real commands: simulate, generate-data, control and report.

On the toy store (tests/conftest.py: an A -> D dataset of the paper machine and the small
models trained on it): a mixed dataset whose held-out changes get no runs and reach no
training set; control on another change (the A -> D models, evaluated there); a report on that
change; A -> D unchanged by ``--transition A-D``; and every bad input a one-line error that
leaves the store as it was.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.data.io import TRANSITION_COLUMN, read_dataset
from hoflon_cli.plants import PAPER
from hoflon_cli.plants.paper import GRADES, PAPER_GRADES, Y_NOMINAL
from hoflon_cli.store import ArtifactStore

LISTED = "A-D,C-F,B-G"
SEED = 5


def _files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def _mixed(cli, store: Path) -> dict:
    args = ("generate-data", "--plant", "paper", "--transitions", LISTED)
    more = ("--runs-per-transition", "2", "--hold-out", "1", "--seed", str(SEED))
    return cli.json_out(cli(store, *args, *more, json=True))


def test_a_mixed_dataset_keeps_its_held_out_changes_out_of_training(store, cli) -> None:
    listed = PAPER_GRADES.parse_list(LISTED)
    held_out = [t.label for t in PAPER_GRADES.held_out(listed, 1, SEED)]
    made = _mixed(cli, store)
    artifacts = ArtifactStore(store)
    dataset = artifacts.resolve(made["artifact"])
    assert dataset.config["held_out"] == held_out
    assert dataset.config["transitions"] == LISTED.split(",")
    assert dataset.config["runs_per_transition"] == 2 and dataset.metrics["n_runs"] == 4
    frame, metadata = read_dataset(dataset.file("data.parquet"), PAPER.spec)
    generated = [t for t in LISTED.split(",") if t not in held_out]
    runs = frame.groupby("run_id")[TRANSITION_COLUMN].first()
    assert list(runs) == [t for t in generated for _ in range(2)]
    assert metadata["transitions"]["held_out"] == held_out
    cli(store, "train-critic", "--plant", "paper", "--profile", "small", "--dataset", dataset.id)
    critic = artifacts.latest("critic", PAPER.id)
    assert dataset.id in critic.parents
    test_runs = critic.metrics["holdout_run_ids"]
    trained = set(runs.index) - set(test_runs)
    assert trained and not {runs[r] for r in trained} & set(held_out)


def test_control_and_report_on_another_grade_change(store, cli) -> None:
    run = ("--episodes", "2", "--steps", "12", "--profile", "small")
    ids = {}
    for policy in ("pi", "hoflon"):
        args = ("control", "--plant", "paper", "--transition", "C-F", "--policy", policy, *run)
        ids[policy] = cli.json_out(cli(store, *args, json=True))["artifact"]
    artifacts = ArtifactStore(store)
    rollout = artifacts.resolve(ids["pi"])
    assert rollout.config["transition"] == "C-F"
    steps = pd.read_parquet(rollout.file("steps.parquet"))
    first = steps[steps["step"] == 0]
    grade_c = (np.array(GRADES["C"]) - Y_NOMINAL) / Y_NOMINAL
    # near grade C at rest: the state draw and 3 % noise only
    assert np.all(np.abs(first[["Y1", "Y2", "Y3"]].to_numpy() - grade_c) < 0.25)
    setpoint_f = np.array(PAPER_GRADES.setpoints["F"])
    np.testing.assert_allclose(
        first[["e1", "e2", "e3"]].to_numpy(), setpoint_f - first[["Y1", "Y2", "Y3"]].to_numpy()
    )
    # the toy A -> D dataset has no C -> F runs: no report until a dataset has some
    result = cli(store, "report", "--plant", "paper", "--transition", "C-F", ok=False)
    assert result.exit_code != 0 and "--transition C-F" in result.output
    assert len(result.output.strip().splitlines()) == 1
    cli(store, "generate-data", "--plant", "paper", "--transition", "C-F", "--runs", "3")
    report = cli.json_out(
        cli(store, "report", "--plant", "paper", "--transition", "C-F", json=True)
    )
    made = artifacts.resolve(report["artifact"])
    assert made.config["transition"] == "C-F"
    assert set(made.config["rollouts"]) == set(ids.values())
    assert made.config["dataset"] == artifacts.latest("dataset", PAPER.id).id
    assert any("no runs of C-F" in w for w in report["warnings"])
    # the A -> D report leaves the C -> F rollouts out; naming one is a one-line error
    result = cli(store, "report", "--plant", "paper", "--rollout", ids["pi"], ok=False)
    assert result.exit_code != 0 and "ran C-F" in result.output


def test_transition_a_d_is_the_default_bit_for_bit(store, cli) -> None:
    run = ("control", "--plant", "paper", "--policy", "pi", "--episodes", "2", "--steps", "8")
    default = cli.json_out(cli(store, *run, json=True))["artifact"]
    explicit = cli.json_out(cli(store, *run, "--transition", "a-d", json=True))["artifact"]
    artifacts = ArtifactStore(store)
    one, two = (
        artifacts.resolve(a).file("steps.parquet").read_bytes() for a in (default, explicit)
    )
    assert one == two
    simulate = ("simulate", "--plant", "paper", "--seed", "3")
    plain = cli.json_out(cli(store, *simulate, json=True))
    named = cli.json_out(cli(store, *simulate, "--transition", "A-D", json=True))
    assert plain == named and plain["transition"] == "A-D"
    out = store.parent / "g-a.parquet"
    other = cli.json_out(cli(store, *simulate, "--transition", "G-A", "--out", str(out), json=True))
    assert other["cumulative_reward"] != plain["cumulative_reward"]
    frame, metadata = read_dataset(out, PAPER.spec)
    assert set(frame[TRANSITION_COLUMN]) == {"G-A"} and metadata["transition"] == "G-A"


@pytest.mark.parametrize(
    ("args", "phrase"),
    [
        (("generate-data", "--plant", "paper", "--transition", "A-Q"), "unknown grade 'Q'"),
        (("generate-data", "--plant", "paper", "--transition", "C-C"), "to another one"),
        (
            ("generate-data", "--plant", "paper", "--transitions", "A-D,C-F",
             "--runs-per-transition", "2", "--hold-out", "3"),
            "leaves no transition",
        ),
        (("generate-data", "--plant", "paper", "--transitions", "all"), "--runs-per-transition"),
        (
            ("generate-data", "--plant", "paper", "--hold-out", "1"),
            "--hold-out goes with --transitions",
        ),
        (("generate-data", "--plant", "poly", "--transition", "A-D"), "has no grades"),
        (("simulate", "--plant", "poly", "--transition", "A-D"), "has no grades"),
        (("control", "--plant", "paper", "--policy", "pi", "--transition", "Z-A"), "unknown grade"),
        (("report", "--plant", "paper", "--transition", "B-B"), "to another one"),
    ],
)  # fmt: skip
def test_bad_grade_input_is_one_line_and_stores_nothing(store, cli, args, phrase) -> None:
    before = _files(store)
    result = cli(store, *args, ok=False)
    assert result.exit_code not in (0, 1), result.output
    assert phrase in result.output and len(result.output.strip().splitlines()) == 1
    assert "Traceback" not in result.output
    assert _files(store) == before


def test_the_controllers_start_from_the_start_grades_inputs(tmp_path) -> None:
    from hoflon_cli.jobs.control import control_settings

    changed = PAPER.for_transition("D-B")
    inputs = PAPER_GRADES.inputs["D"]
    assert control_settings(changed, "hoflon").initial_action == inputs
    assert control_settings(changed, "oracle").initial_plan == inputs
    assert control_settings(PAPER, "hoflon").initial_action == PAPER_GRADES.inputs["A"]
    chosen = tmp_path / "chosen.toml"
    chosen.write_text("[control]\ninitial_action = [0.1, 0.2, 0.3, 0.4]\n")
    kept = control_settings(changed, "hoflon", config_path=chosen).initial_action
    assert kept == (0.1, 0.2, 0.3, 0.4)  # a value set on purpose stays
