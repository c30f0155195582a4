"""Grade changes through the real commands: simulate, generate-data, control and report.

On the toy store (tests/conftest.py: an A -> D dataset of the paper machine and the small
models trained on it): a mixed dataset whose held-out changes get no runs and reach no
training set (and a file carrying runs of a change it holds out refused); control on another
change (the A -> D models, evaluated there); a report on that change; A -> D artifacts holding
what they held before grade changes (content hashes pinned at commit ab60c66), with or without
``--transition A-D``; and every bad input a one-line error that leaves the store as it was.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.data.generate import generate_dataset, generate_mixed, plan_mixed
from hoflon_cli.data.io import TRANSITION_COLUMN, read_dataset, write_dataset
from hoflon_cli.errors import DatasetError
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
    frame, metadata = read_dataset(dataset.file("data.parquet"), PAPER.spec, grades=PAPER.grades)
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
    cli(store, "train-aae", "--plant", "paper", "--profile", "small", "--dataset", dataset.id)
    aae = artifacts.latest("aae", PAPER.id)
    assert dataset.id in aae.parents
    trained = set(runs.index) - set(aae.metrics["holdout_run_ids"])
    assert trained and not {runs[r] for r in trained} & set(held_out)


def test_training_refuses_a_file_with_runs_of_a_change_it_holds_out(store, cli) -> None:
    listed = PAPER_GRADES.parse_list(LISTED)
    plan = plan_mixed(PAPER, listed, 2, seed=SEED, n_held_out=1)
    made = generate_mixed(PAPER, plan, n_steps=20)
    edited = made.frame.copy()
    edited.loc[edited["run_id"] == 0, TRANSITION_COLUMN] = plan.held_out[0].label
    path = store.parent / "edited.parquet"
    write_dataset(edited, made.metadata, path)
    before = _files(store)
    for kind in ("critic", "aae"):
        args = ("--plant", "paper", "--profile", "small", "--dataset", str(path))
        result = cli(store, f"train-{kind}", *args, ok=False)
        assert result.exit_code not in (0, 1), result.output
        assert f"run 0 is of {plan.held_out[0].label}" in result.output
        assert len(result.output.strip().splitlines()) == 1
    assert _files(store) == before


def test_control_reads_the_historical_runs_before_the_episodes(store, cli, monkeypatch) -> None:
    import hoflon_cli.evaluate.closed_loop as closed_loop
    import hoflon_cli.jobs.data as data_job
    from hoflon_cli.jobs.control import control

    dataset = ArtifactStore(store).resolve(_mixed(cli, store)["artifact"])
    generated = [t for t in LISTED.split(",") if t not in dataset.config["held_out"]]

    def bad_file(*args, **kwargs):
        raise DatasetError("a bad dataset file")

    def no_episodes(*args, **kwargs):
        raise AssertionError("the episodes ran before the dataset was read")

    monkeypatch.setattr(data_job, "read_dataset", bad_file)
    monkeypatch.setattr(closed_loop, "evaluate", no_episodes)
    with pytest.raises(DatasetError, match="a bad dataset file"):
        control(
            ArtifactStore(store), PAPER, "pi", episodes=1, steps=4, artifact=dataset.id,
            transition=generated[-1],
        )  # fmt: skip


# Produced at commit ab60c66 (before grade changes), with this venv's pyarrow/pandas: an A -> D
# dataset file (generate_dataset(PAPER, 2, seed=7, n_steps=20), write_dataset), a PI rollout's
# steps.parquet (control --policy pi --episodes 2 --steps 12 --seed 3) and simulate --out
# (--seed 3 --steps 15), hashed by content (_sha): the files' bytes were checked equal to
# ab60c66's too. To regenerate: git worktree add /tmp/ab60 ab60c66; PYTHONPATH=/tmp/ab60 ...
AB60C66_SHA256 = {
    "dataset": "97a1bb135dde74cd47322d4e7848f13fdbda8291cd930034ccfa690f9c3e08c7",
    "steps": "4bce0754cd3225be91e3592e6c1f140ff5157abfa7c32a80d9769a8095b6cef7",
    "simulate": "4c1831415c7ae6654994099d7a09396a0f1d608e61ea4b00147e2f362432f847",
}
AB60C66_ROLLOUT_CONFIG = {
    "strategy": "pi", "plant": "paper-machine", "n_episodes": 2, "n_steps": 12, "seed": 3,
    "jobs": 1, "solver": None, "control": None,
    "safety_limits": ["|dU1| <= 50 per step", "|dU2| <= 20 per step",
                      "|dU3| <= 0.2 per step", "|dU4| <= 10 per step"],
}  # fmt: skip
AB60C66_SIMULATE_KEYS = {"plant", "policy", "seed", "steps", "cumulative_reward", "rmse", "final"}


def _sha(path: Path) -> str:
    """SHA-256 of a Parquet file's content: hoflon's metadata, then every column's name, type
    and values. Not of its bytes, which name the pyarrow that wrote them (``created_by``) and
    carry pandas' own metadata with its version: a new pyarrow or pandas changes those, not the
    data."""
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    digest = hashlib.sha256((table.schema.metadata or {}).get(b"hoflon", b""))
    for field, column in zip(table.schema, table.columns, strict=True):
        digest.update(f"\n{field.name}:{field.type}\n".encode())
        values = column.to_numpy(zero_copy_only=False)
        if values.dtype == object:
            digest.update("\x1f".join(map(str, values)).encode())
        else:
            digest.update(np.ascontiguousarray(values).tobytes())
    return digest.hexdigest()


def test_a_to_d_artifacts_are_the_bytes_written_before_grade_changes(store, cli) -> None:
    generated = generate_dataset(PAPER, 2, seed=7, n_steps=20)
    path = store.parent / "a-d.parquet"
    write_dataset(generated.frame, generated.metadata, path)
    assert _sha(path) == AB60C66_SHA256["dataset"]
    for on in ((), ("--transition", "A-D")):
        run = ("control", "--plant", "paper", "--policy", "pi", "--episodes", "2")
        made = cli.json_out(cli(store, *run, "--steps", "12", "--seed", "3", *on, json=True))
        rollout = ArtifactStore(store).resolve(made["artifact"])
        assert _sha(rollout.file("steps.parquet")) == AB60C66_SHA256["steps"]
        assert dict(rollout.config) == AB60C66_ROLLOUT_CONFIG
        out = store.parent / "sim.parquet"
        simulate = ("simulate", "--plant", "paper", "--seed", "3", "--steps", "15", *on)
        summary = cli.json_out(cli(store, *simulate, "--out", str(out), json=True))
        assert _sha(out) == AB60C66_SHA256["simulate"]
        assert set(summary) == AB60C66_SIMULATE_KEYS | {"out"}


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
    assert plain == named and "transition" not in plain  # A -> D records no change
    out = store.parent / "g-a.parquet"
    other = cli.json_out(cli(store, *simulate, "--transition", "G-A", "--out", str(out), json=True))
    assert other["cumulative_reward"] != plain["cumulative_reward"]
    frame, metadata = read_dataset(out, PAPER.spec, grades=PAPER.grades)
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
