"""One controller for several grade changes: models conditioned on the target, and one rollout
of many changes (``control --transitions``).

A mixed toy dataset (four changes, one held out) trains a critic, an AAE and an IQL policy with
``condition = "target"``: the set-point of every tracked output joins their features, taken
from each run's change. ``control --transitions`` then runs every listed change into one
rollout whose episodes of a change are exactly those of ``--transition`` alone.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.control.features import FeatureLayout
from hoflon_cli.data.generate import generate_mixed, plan_mixed
from hoflon_cli.data.io import TRANSITION_COLUMN
from hoflon_cli.errors import HoflonError
from hoflon_cli.jobs.data import runs_by_target, with_targets
from hoflon_cli.plants import PAPER, POLY
from hoflon_cli.plants.paper import GRADES, PAPER_GRADES, Y_NOMINAL
from hoflon_cli.store import ArtifactStore

LISTED = "A-D,C-F,B-G,D-B"
SEED = 5
CONDITIONED = """
[critic]
condition = "target"
[aae]
condition = "target"
[iql]
condition = "target"
"""


def _files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def _scaled(grade: str) -> np.ndarray:
    return (np.array(GRADES[grade]) - Y_NOMINAL) / Y_NOMINAL


def test_the_conditioned_spec_adds_the_target_after_the_state() -> None:
    spec = PAPER.spec
    conditioned = spec.conditioned()
    target = ("sp_Y1", "sp_Y2", "sp_Y3")
    assert spec.setpoint_features == target
    assert conditioned.state_features == spec.state_features + target
    assert conditioned.critic_features == conditioned.state_features + spec.action_names
    assert conditioned.aae_features == spec.aae_features + target
    # the spec itself (what datasets and model files record) is unchanged
    assert spec.to_dict() == PAPER.spec.to_dict() and "sp_Y1" not in spec.critic_features


def test_every_row_carries_the_set_point_of_its_runs_change() -> None:
    plan = plan_mixed(PAPER, PAPER_GRADES.parse_list(LISTED), 2, seed=SEED, n_held_out=1)
    frame = with_targets(generate_mixed(PAPER, plan, n_steps=6).frame, PAPER)
    for _, rows in frame.groupby("run_id"):
        target = rows[TRANSITION_COLUMN].iloc[0].split("-")[1]
        np.testing.assert_allclose(
            rows[["sp_Y1", "sp_Y2", "sp_Y3"]].to_numpy(), np.tile(_scaled(target), (6, 1))
        )
    assert frame[TRANSITION_COLUMN].nunique() == 3  # one of the four is held out


def test_a_dataset_without_a_transition_column_is_the_default_change() -> None:
    plan = plan_mixed(PAPER, PAPER_GRADES.parse_list("A-D,C-F"), 1, seed=SEED)
    frame = generate_mixed(PAPER, plan, n_steps=3).frame.drop(columns=TRANSITION_COLUMN)
    out = with_targets(frame, PAPER)
    np.testing.assert_allclose(
        out[["sp_Y1", "sp_Y2", "sp_Y3"]].to_numpy(), np.tile(_scaled("D"), (6, 1))
    )
    with pytest.raises(HoflonError, match="grade changes"):
        with_targets(frame, POLY)


def test_the_feature_layout_fills_the_target_of_the_episodes_change() -> None:
    plant = PAPER.for_transition("C-F")
    names = (*plant.spec.conditioned().state_features,)
    layout = FeatureLayout(plant.spec, names, "IQL policy")
    y = np.full((2, 3), 0.1)
    e = np.full((2, 3), -0.2)
    integrators = np.zeros((2, 4))
    rows = layout.base(y, e, integrators).rows
    np.testing.assert_allclose(rows[:, -3:], np.tile(_scaled("F"), (2, 1)))
    np.testing.assert_allclose(rows[:, :3], y)


@pytest.fixture
def conditioned(store: Path, cli, tmp_path: Path) -> dict[str, str]:
    """A mixed dataset (one of four changes held out) and conditioned small models on it."""
    return train_mixed(store, cli, tmp_path / "conditioned.toml", CONDITIONED)


def train_mixed(store: Path, cli, config: Path, settings: str) -> dict[str, str]:
    """The artifact ids of a mixed dataset of LISTED (one change held out) and of small critic,
    AAE and IQL models trained on it with the config text ``settings`` (written to ``config``)."""
    config.write_text(settings, encoding="utf-8")
    args = ("generate-data", "--plant", "paper", "--transitions", LISTED)
    more = ("--runs-per-transition", "3", "--hold-out", "1", "--seed", str(SEED))
    dataset = cli.json_out(cli(store, *args, *more, json=True))["artifact"]
    ids = {"dataset": dataset}
    for kind in ("critic", "aae", "iql"):
        run = (f"train-{kind}", "--plant", "paper", "--profile", "small", "--dataset", dataset)
        ids[kind] = cli.json_out(cli(store, *run, "--config", str(config), json=True))["artifact"]
    return ids


def test_conditioned_models_see_the_target_and_control_every_change(
    store: Path, cli, conditioned: dict[str, str]
) -> None:
    artifacts = ArtifactStore(store)
    for kind in ("critic", "aae", "iql"):
        meta = json.loads((artifacts.resolve(conditioned[kind]).path / "model.json").read_text())
        assert meta["config"]["condition"] == "target"
        assert {"sp_Y1", "sp_Y2", "sp_Y3"} <= set(meta["features"])
        if kind == "aae":  # the target ends the AAE's features
            assert meta["features"][-3:] == ["sp_Y1", "sp_Y2", "sp_Y3"]
    models = ("--critic", conditioned["critic"], "--aae", conditioned["aae"])
    models += ("--iql", conditioned["iql"])
    run = ("--episodes", "2", "--steps", "8", "--profile", "small", "--seed", "3", *models)
    for policy in ("hoflon", "iql", "pi"):
        jobs = ("--jobs", "2") if policy == "hoflon" else ()  # whole changes side by side
        mixed = cli.json_out(
            cli(store, "control", "--plant", "paper", "--transitions", LISTED, "--policy",
                policy, *run, *jobs, json=True)
        )  # fmt: skip
        rollout = artifacts.resolve(mixed["artifact"])
        held_out = artifacts.resolve(conditioned["dataset"]).config["held_out"]
        assert rollout.config["transitions"] == LISTED.split(",")
        assert rollout.config["held_out"] == held_out == rollout.config["unseen"]
        steps = pd.read_parquet(rollout.file("steps.parquet"))
        table = pd.read_parquet(rollout.file("episodes.parquet"))
        assert list(table["run_id"]) == list(range(8))
        by = rollout.metrics["by_transition"]
        for label in LISTED.split(","):
            ok = table[(table["transition"] == label) & (table["status"] == "ok")]
            assert by[label]["mean"] == pytest.approx(ok["cumulative_reward"].mean())
        # a change's episodes are the same alone as among the others
        alone = cli.json_out(
            cli(store, "control", "--plant", "paper", "--transition", "C-F", "--policy", policy,
                *run, json=True)
        )  # fmt: skip
        single = pd.read_parquet(artifacts.resolve(alone["artifact"]).file("steps.parquet"))
        part = steps[steps["transition"] == "C-F"].drop(columns=["transition", "episode"])
        part = part.assign(run_id=part["run_id"] - 2).reset_index(drop=True)
        exclude = [c for c in ("solve_ms",) if c in single.columns]  # wall time differs
        pd.testing.assert_frame_equal(part.drop(columns=exclude), single.drop(columns=exclude))
    # the single-change report leaves a rollout of several changes out, by name a one-line error
    result = cli(store, "report", "--plant", "paper", "--rollout", mixed["artifact"], ok=False)
    assert result.exit_code != 0 and "grade changes" in result.output
    assert len(result.output.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("args", "phrase"),
    [
        (("--plant", "paper", "--transitions", "all", "--transition", "C-F"), "not both"),
        (("--plant", "poly", "--transitions", "all"), "no grades"),
        (("--plant", "paper", "--transitions", "A-D,A-H"), "H"),
        (("--plant", "paper", "--transitions", "A-D,C-C"), "C-C"),
        (("--plant", "paper", "--transitions", "A-D,A-D"), "twice"),
    ],
)
def test_bad_lists_of_changes_are_one_line_and_store_nothing(store, cli, args, phrase) -> None:
    before = _files(store)
    result = cli(store, "control", *args, "--policy", "pi", "--episodes", "1", ok=False)
    assert result.exit_code not in (0, 1), result.output
    assert phrase in result.output and len(result.output.strip().splitlines()) == 1
    assert _files(store) == before


def test_conditioning_a_plant_without_grades_is_one_line(store, cli, tmp_path: Path) -> None:
    config = tmp_path / "conditioned.toml"
    config.write_text(CONDITIONED, encoding="utf-8")
    before = _files(store)
    for kind in ("critic", "aae", "iql"):
        args = (f"train-{kind}", "--plant", "poly", "--profile", "small", "--config", str(config))
        result = cli(store, *args, ok=False)
        assert result.exit_code not in (0, 1) and "grade changes" in result.output, result.output
        assert len(result.output.strip().splitlines()) == 1
    result = cli(
        store, "train-critic", "--plant", "paper", "--config", str(_bad(tmp_path)), ok=False
    )
    assert result.exit_code not in (0, 1) and "condition" in result.output
    assert _files(store) == before


def _bad(tmp_path: Path) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text('[critic]\ncondition = "grade"\n', encoding="utf-8")
    return path


def test_tune_scores_a_trial_on_every_listed_change(
    store: Path, cli, conditioned: dict[str, str], tmp_path: Path
) -> None:
    space = tmp_path / "space.toml"
    space.write_text('[control.w_ae]\ntype = "float"\nlow = 0.01\nhigh = 1.0\n', encoding="utf-8")
    written = tmp_path / "tuned.toml"
    models = ("--critic", conditioned["critic"], "--aae", conditioned["aae"])
    run = ("--plant", "paper", "--episodes", "1", "--steps", "6", "--profile", "small", *models)
    made = cli.json_out(
        cli(store, "tune", *run, "--space", str(space), "--trials", "2", "--batch-size", "2",
            "--transitions", "A-D,C-F", "--write-config", str(written), json=True)
    )  # fmt: skip
    study = ArtifactStore(store).resolve(made["artifact"])
    assert study.config["transitions"] == ["A-D", "C-F"]
    assert "--transitions A-D,C-F" in study.config["command"]
    episodes = pd.read_parquet(study.file("episodes.parquet"))
    best = study.metrics["best"]["trial"]
    chosen = episodes[episodes["trial"] == best].sort_values("run_id")
    assert list(chosen["run_id"]) == [0, 1]  # one episode of each change
    # the trial's episodes are control's validation episodes of those changes, settings alike
    mixed = cli.json_out(
        cli(store, "control", *run, "--transitions", "A-D,C-F", "--validation", "--config",
            str(written), json=True)
    )  # fmt: skip
    table = pd.read_parquet(
        ArtifactStore(store).resolve(mixed["artifact"]).file("episodes.parquet")
    )
    assert list(table["cumulative_reward"]) == list(chosen["cumulative_reward"])
    # logged: the changes the models' dataset has runs of
    logged = cli.json_out(
        cli(store, "tune", *run, "--space", str(space), "--trials", "1", "--batch-size", "1",
            "--transitions", "logged", "--steps", "3", json=True)
    )  # fmt: skip
    dataset = ArtifactStore(store).resolve(conditioned["dataset"]).config
    expected = [t for t in dataset["transitions"] if t not in dataset["held_out"]]
    assert ArtifactStore(store).resolve(logged["artifact"]).config["transitions"] == expected
    # a resumed study keeps its changes
    result = cli(store, "tune", "--plant", "paper", "--resume", study.id, "--trials", "1",
                 "--transitions", "A-D", ok=False)  # fmt: skip
    assert result.exit_code not in (0, 1) and "--transitions A-D differs" in result.output
    result = cli(
        store, "tune", "--plant", "poly", "--trials", "1", "--transitions", "all", ok=False
    )
    assert result.exit_code not in (0, 1) and "no grades" in result.output


PER_TARGET = CONDITIONED.replace('"target"', '"per-target"')


def test_runs_are_grouped_by_the_target_of_their_change() -> None:
    plan = plan_mixed(PAPER, PAPER_GRADES.parse_list("A-D,C-D,B-G"), 2, seed=SEED)
    frame = generate_mixed(PAPER, plan, n_steps=3).frame
    groups = runs_by_target(frame, PAPER)
    assert list(groups) == ["D", "G"]
    assert set(groups["D"][TRANSITION_COLUMN]) == {"A-D", "C-D"}
    assert groups["D"]["run_id"].nunique() == 4 and len(groups["G"]) == 6
    with pytest.raises(HoflonError, match="grade changes"):
        runs_by_target(frame, POLY)


def test_a_per_target_model_is_the_model_of_its_targets_runs(
    store: Path, cli, tmp_path: Path
) -> None:
    from hoflon_cli.data.io import read_dataset, write_dataset

    config = tmp_path / "per-target.toml"
    config.write_text(PER_TARGET, encoding="utf-8")
    args = ("generate-data", "--plant", "paper", "--transitions", "A-D,C-F,B-F,D-B")
    made = cli.json_out(cli(store, *args, "--runs-per-transition", "3", json=True))
    artifacts = ArtifactStore(store)
    dataset = artifacts.resolve(made["artifact"])
    train = ("--plant", "paper", "--profile", "small", "--dataset", dataset.id)
    ids = {
        kind: cli.json_out(cli(store, f"train-{kind}", *train, "--config", str(config),
                               json=True))["artifact"]
        for kind in ("critic", "aae", "iql")
    }  # fmt: skip
    critic = artifacts.resolve(ids["critic"])
    assert sorted(critic.metrics["targets"]) == ["B", "D", "F"]
    assert set(critic.metrics["holdout_run_ids"]) == {
        r for m in critic.metrics["targets"].values() for r in m["holdout_run_ids"]
    }
    # target F's critic is the critic of the runs towards F alone, byte for byte
    frame, metadata = read_dataset(dataset.file("data.parquet"), PAPER.spec, grades=PAPER.grades)
    towards_f = frame[frame[TRANSITION_COLUMN].str.endswith("-F")]
    path = tmp_path / "towards-f.parquet"
    write_dataset(towards_f.reset_index(drop=True), metadata, path)
    alone = cli.json_out(
        cli(store, "train-critic", "--plant", "paper", "--profile", "small", "--dataset",
            str(path), json=True)
    )  # fmt: skip
    member = (critic.path / "target_F" / "model.ubj").read_bytes()
    assert member == (artifacts.resolve(alone["artifact"]).path / "model.ubj").read_bytes()
    # every change runs on its target's models; a change to a grade without one is refused
    run = ("control", "--plant", "paper", "--episodes", "1", "--steps", "6", "--profile", "small",
           "--critic", ids["critic"], "--aae", ids["aae"], "--iql", ids["iql"])  # fmt: skip
    for policy in ("hoflon", "iql"):
        mixed = cli.json_out(
            cli(store, *run, "--transitions", "C-F,D-B,G-F", "--policy", policy, json=True)
        )
        by = artifacts.resolve(mixed["artifact"]).metrics["by_transition"]
        assert set(by) == {"C-F", "D-B", "G-F"} and all(c["n"] == 1 for c in by.values())
        before = _files(store)
        result = cli(store, *run, "--transitions", "C-F,B-G", "--policy", policy, ok=False)
        assert result.exit_code not in (0, 1) and "no model for target grade G" in result.output
        assert len(result.output.strip().splitlines()) == 1 and _files(store) == before


def test_the_report_leaves_validation_rollouts_out(store: Path, cli) -> None:
    run = ("control", "--plant", "paper", "--policy", "pi", "--episodes", "1", "--steps", "5")
    evaluated = cli.json_out(cli(store, *run, json=True))["artifact"]
    validated = cli.json_out(cli(store, *run, "--validation", json=True))["artifact"]
    assert ArtifactStore(store).resolve(validated).config["purpose"] == "validation"
    report = cli.json_out(cli(store, "report", "--plant", "paper", json=True))
    chosen = ArtifactStore(store).resolve(report["artifact"]).config["rollouts"]
    assert evaluated in chosen and validated not in chosen
