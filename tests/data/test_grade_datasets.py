"""Datasets of grade changes: one transition alone or several mixed, hold-outs, the column.

A transition's runs must be the same alone as in a mixed dataset (their seeds depend on the
transition and the run only); the held-out transitions must never reach a training set; the
``transition`` column must round-trip through the dataset files, and a dataset without it
(every dataset written before grade changes) reads as the plant's default change.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.data.generate import (
    generate_dataset,
    generate_mixed,
    plan_mixed,
    simulate_episode,
)
from hoflon_cli.data.io import (
    TRANSITION_COLUMN,
    read_dataset,
    run_transitions,
    validate_dataset,
    write_dataset,
)
from hoflon_cli.errors import DatasetError, HoflonError, PlantError
from hoflon_cli.learn.features import split_runs
from hoflon_cli.plants import PAPER, POLY
from hoflon_cli.plants.paper import PAPER_GRADES

STEPS = 25
SIGNALS = [c for c in PAPER.spec.columns if c != "run_id"]


def _runs_of(frame: pd.DataFrame, label: str) -> pd.DataFrame:
    return frame[frame[TRANSITION_COLUMN] == label].reset_index(drop=True)


@pytest.fixture(scope="module")
def mixed():
    listed = PAPER_GRADES.parse_list("A-D,C-F,B-G,G-B,E-C")
    plan = plan_mixed(PAPER, listed, 3, seed=11, n_held_out=2)
    return generate_mixed(PAPER, plan, n_steps=STEPS, jobs=2)


def test_a_transitions_runs_are_the_same_alone_as_in_a_mixed_dataset(mixed):
    generated = mixed.metadata["transitions"]["generated"]
    assert len(generated) == 3
    for label in generated:
        alone = generate_dataset(PAPER.for_transition(label), 3, seed=11, n_steps=STEPS).frame
        in_mix = _runs_of(mixed.frame, label)
        np.testing.assert_array_equal(in_mix[SIGNALS].to_numpy(), alone[SIGNALS].to_numpy())
        first = simulate_episode(PAPER.for_transition(label), seed=11, n_steps=STEPS)
        np.testing.assert_array_equal(in_mix[SIGNALS].to_numpy()[:STEPS], first[SIGNALS].to_numpy())
    # with other company and one worker, the same runs again
    listed = PAPER_GRADES.parse_list(f"{generated[1]},A-B")
    other = generate_mixed(PAPER, plan_mixed(PAPER, listed, 3, seed=11), n_steps=STEPS)
    np.testing.assert_array_equal(
        _runs_of(other.frame, generated[1])[SIGNALS].to_numpy(),
        _runs_of(mixed.frame, generated[1])[SIGNALS].to_numpy(),
    )


def test_runs_differ_between_transitions_and_record_their_seeds(mixed):
    frame = mixed.frame
    first_states = frame[frame["step"] == 0].groupby(TRANSITION_COLUMN)["Y1"].first()
    assert first_states.nunique() == len(first_states)
    keys = [tuple(s["spawn_key"]) for s in mixed.metadata["run_seeds"]]
    assert len(set(keys)) == len(keys) == frame["run_id"].nunique() == 9
    assert sorted(frame["run_id"].unique()) == list(range(9))


def test_a_file_with_runs_of_a_change_it_holds_out_is_refused(mixed, tmp_path):
    record = mixed.metadata["transitions"]
    held_out = record["held_out"]
    assert len(held_out) == 2 and set(held_out) <= set(record["listed"])
    assert held_out == [t.label for t in PAPER_GRADES.held_out(
        PAPER_GRADES.parse_list(",".join(record["listed"])), 2, seed=11)]  # fmt: skip
    path = tmp_path / "mixed.parquet"
    write_dataset(mixed.frame, mixed.metadata, path)
    frame, metadata = read_dataset(path, PAPER.spec, grades=PAPER.grades)
    assert metadata["transitions"]["held_out"] == held_out
    split = split_runs(frame["run_id"].to_numpy(), holdout_runs=2)
    seen = set(frame.loc[split.train, TRANSITION_COLUMN]) | set(
        frame.loc[split.test, TRANSITION_COLUMN]
    )
    assert seen == set(record["generated"]) and not seen & set(held_out)
    # hand-edited: run 4's rows relabelled as a held-out change, the metadata still holding it
    # out; reading refuses it rather than dropping the run (docs/method.md §4.1)
    edited = mixed.frame.copy()
    edited.loc[edited["run_id"] == 4, TRANSITION_COLUMN] = held_out[0]
    write_dataset(edited, mixed.metadata, path)
    with pytest.raises(DatasetError, match=f"run 4 is of {held_out[0]}, which the dataset holds"):
        read_dataset(path, PAPER.spec, grades=PAPER.grades)


def test_mixed_labels_follow_the_run_ids_whatever_the_run_lengths(monkeypatch):
    import hoflon_cli.data.generate as generate

    listed = PAPER_GRADES.parse_list("C-F,B-G")
    real = generate._run_chunk

    def uneven(definition, plant, seed, runs, first_id, randomize):  # C-F's runs end early
        frame, params = real(definition, plant, seed, runs, first_id, randomize)
        if definition.transition_label == "C-F":
            frame = frame[frame["step"] < STEPS - 5].reset_index(drop=True)
        return frame, params

    monkeypatch.setattr(generate, "_run_chunk", uneven)
    made = generate_mixed(PAPER, plan_mixed(PAPER, listed, 2, seed=3), n_steps=STEPS)
    labels = made.frame.groupby("run_id")[TRANSITION_COLUMN].agg(set)
    assert list(labels) == [{"C-F"}, {"C-F"}, {"B-G"}, {"B-G"}]


def test_a_mixed_plan_is_checked_and_drawn_once(monkeypatch):
    calls = []
    real = type(PAPER_GRADES).held_out

    def counted(self, *args):
        calls.append(args)
        return real(self, *args)

    monkeypatch.setattr(type(PAPER_GRADES), "held_out", counted)
    plan = plan_mixed(PAPER, PAPER_GRADES.parse_list("A-D,C-F,B-G"), 1, seed=2, n_held_out=1)
    generate_mixed(PAPER, plan, n_steps=5)
    assert len(calls) == 1 and plan.n_runs == 2
    for bad, phrase in [({"runs_per_transition": 0}, "--runs-per-transition must"),
                        ({"n_held_out": -1}, "--hold-out must"),
                        ({"n_held_out": 3}, "leaves no transition")]:  # fmt: skip
        args = {"runs_per_transition": 1, "n_held_out": 0, **bad}
        with pytest.raises(HoflonError, match=phrase):
            plan_mixed(
                PAPER, plan.listed, args["runs_per_transition"], n_held_out=args["n_held_out"]
            )


def test_the_transition_column_round_trips_and_old_datasets_read_as_a_to_d(mixed, tmp_path):
    path = tmp_path / "mixed.parquet"
    write_dataset(mixed.frame, mixed.metadata, path)
    frame, metadata = read_dataset(path, PAPER.spec, grades=PAPER.grades)
    assert list(frame.columns) == [*PAPER.spec.columns, TRANSITION_COLUMN]
    assert metadata["schema_version"] == 2
    pd.testing.assert_frame_equal(frame, mixed.frame)
    labels = run_transitions(frame, "A-D")
    assert list(labels.index) == list(range(9)) and set(labels) == set(frame[TRANSITION_COLUMN])
    today = generate_dataset(PAPER, 2, seed=1, n_steps=STEPS)
    assert TRANSITION_COLUMN not in today.frame.columns
    assert today.metadata["schema_version"] == 1 and "transitions" not in today.metadata
    assert set(run_transitions(today.frame, "A-D")) == {"A-D"}


def test_bad_transition_columns_are_refused_in_one_line(mixed):
    cases = {
        "names no change": ("A", "must name a grade change"),
        "to itself": ("D-D", "must name a grade change"),
        "not text": (3.0, "must name a grade change"),
        "unknown grades": ("X-Y", "got 'X-Y' at run 0"),
        "lowercase": ("c-f", "got 'c-f' at run 0"),
    }
    for value, phrase in cases.values():
        bad = mixed.frame.copy()
        bad[TRANSITION_COLUMN] = bad[TRANSITION_COLUMN].astype(object)
        bad.loc[bad["run_id"] == 0, TRANSITION_COLUMN] = value
        with pytest.raises(DatasetError, match=phrase) as err:
            validate_dataset(bad, PAPER.spec, grades=PAPER.grades)
        assert "\n" not in str(err.value) and "'transition'" in str(err.value)
    bad = mixed.frame.copy()
    bad.loc[STEPS + 4, TRANSITION_COLUMN] = "A-B"  # run 1 changes its transition mid-run
    with pytest.raises(DatasetError, match="run 1 changes its 'transition' mid-run"):
        validate_dataset(bad, PAPER.spec, grades=PAPER.grades)
    # a plant without grades has no transition column, whatever its text
    poly = generate_dataset(POLY, 1, seed=0, n_steps=5).frame
    poly[TRANSITION_COLUMN] = "A-D"
    with pytest.raises(DatasetError, match="'transition' \\('A-D' at run 0\\).*has none"):
        validate_dataset(poly, POLY.spec, grades=POLY.grades)


def test_a_single_grade_change_dataset_is_labelled():
    changed = generate_dataset(PAPER.for_transition("F-A"), 2, seed=4, n_steps=STEPS)
    assert set(changed.frame[TRANSITION_COLUMN]) == {"F-A"}
    episode = simulate_episode(PAPER.for_transition("F-A"), seed=4, n_steps=STEPS)
    pd.testing.assert_frame_equal(episode, changed.frame.iloc[:STEPS])
    assert TRANSITION_COLUMN not in simulate_episode(PAPER, seed=4, n_steps=STEPS).columns
    assert changed.metadata["transitions"] == {"generated": ["F-A"]}
    assert changed.metadata["plant"]["setpoint"] == [0.0, 0.0, 0.0]
    with pytest.raises(PlantError, match="no grades"):
        plan_mixed("poly", (), 2)


def test_same_seed_same_mixed_dataset_bytes_whatever_the_workers(mixed, tmp_path):
    listed = PAPER_GRADES.parse_list("A-D,C-F,B-G,G-B,E-C")
    plan = plan_mixed(PAPER, listed, 3, seed=11, n_held_out=2)
    alone = generate_mixed(PAPER, plan, n_steps=STEPS, jobs=1)
    paths = [tmp_path / "jobs2.parquet", tmp_path / "jobs1.parquet"]
    for generated, path in zip((mixed, alone), paths, strict=True):
        write_dataset(generated.frame, generated.metadata, path)
    assert paths[0].read_bytes() == paths[1].read_bytes()
    other = generate_mixed(
        PAPER, plan_mixed(PAPER, listed, 3, seed=12, n_held_out=2), n_steps=STEPS
    )
    assert not other.frame[SIGNALS].equals(mixed.frame[SIGNALS])  # the seed does matter
