"""import-data reads the authors' real log files as they are and recomputes what a log lacks.

The fixtures in ``authors_logs/`` are the first three runs of each of the authors' logs, byte
for byte as their public scripts write them. The same layouts are also written here from
hoflon's own simulators, and a log holding only the measurements and the actions: every
derived column an import recomputes must equal the generator's own column.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.data.generate import generate_dataset
from hoflon_cli.data.importer import derived_columns, import_log, layouts
from hoflon_cli.errors import DatasetError
from hoflon_cli.plants import PAPER, POLY

LOGS = Path(__file__).resolve().parent / "authors_logs"
POLY_LOG = LOGS / "poly_multi_run_dataset_3runs.csv"
PAPER_LOG = LOGS / "paper_machine_batch_log_scaled_3runs.csv"


@pytest.fixture(scope="module")
def generated() -> dict[str, pd.DataFrame]:
    """Three runs of each plant from hoflon's own generator."""
    return {p.id: generate_dataset(p, 3, seed=4).frame for p in (POLY, PAPER)}


def authors_layout(frame: pd.DataFrame, plant) -> pd.DataFrame:
    """A generated dataset in the authors' layout (their names, their column order)."""
    layout = plant.authors_layout
    ours = {theirs: ours for theirs, ours in layout.renames.items()}
    return pd.DataFrame({c: frame[ours.get(c, c)] for c in layout.columns})


def test_the_authors_files_import_as_they_are() -> None:
    poly = import_log(POLY, POLY_LOG)
    assert poly.metadata["source"]["layout"] == "authors-poly"
    assert poly.frame["run_id"].nunique() == 3 and len(poly.frame) == 600
    # every derived column the authors logged agrees with hoflon's recomputation
    assert set(poly.metadata["checked"]) == {
        "time_min", "err_P", "err_T", "int_err_P", "int_err_T", "reward",
    }  # fmt: skip
    assert poly.metadata["recomputed"] == {}
    logged = pd.read_csv(POLY_LOG)
    assert np.array_equal(poly.frame["M"], logged["A"])  # the authors' A is the monomer
    assert np.array_equal(poly.frame["step"], np.tile(np.arange(200), 3))  # no step column

    paper = import_log(PAPER, PAPER_LOG)
    assert paper.metadata["source"]["layout"] == "authors-paper"
    assert set(paper.metadata["checked"]) == {"e1", "e2", "e3", "err_metric", "reward"}
    assert sorted(paper.metadata["recomputed"]) == ["int1", "int2", "int3", "int4"]
    assert "Ki" in paper.metadata["recomputed"]["int1"]
    logged = pd.read_csv(PAPER_LOG)
    assert not np.allclose(paper.frame["int1"], logged["int1"])  # Ki-weighted there, plain here
    e1 = paper.frame.groupby("run_id")["e1"].cumsum()  # loop 1 integrates e1 (never held here)
    assert np.allclose(paper.frame["int1"], e1)
    assert np.allclose(paper.frame["time_min"], (paper.frame["step"] + 1) * 0.5)


@pytest.mark.parametrize("plant", [POLY, PAPER], ids=["poly", "paper"])
def test_the_authors_layout_written_by_hoflons_simulator(plant, generated, tmp_path) -> None:
    frame = generated[plant.id]
    path = tmp_path / "log.csv"
    authors_layout(frame, plant).to_csv(path, index=False)
    imported = import_log(plant, path)
    assert imported.metadata["source"]["layout"] == plant.authors_layout.name
    for column in plant.spec.columns:
        if column in plant.authors_layout.replaced and column == "int3":
            continue  # see test_a_log_of_only_measurements_and_actions
        assert np.array_equal(imported.frame[column], frame[column]), column


@pytest.mark.parametrize("plant", [POLY, PAPER], ids=["poly", "paper"])
def test_a_log_of_only_measurements_and_actions(plant, generated, tmp_path) -> None:
    frame, spec = generated[plant.id], plant.spec
    path = tmp_path / "historian.csv"
    frame[["run_id", *spec.observation_names, *spec.action_names]].to_csv(path, index=False)
    imported = import_log(plant, path)
    assert imported.metadata["source"]["layout"] == "hoflon"
    assert imported.metadata["checked"] == [] and imported.metadata["recomputed"] == {}
    for column in derived_columns(spec):
        recomputed, own = imported.frame[column].to_numpy(), frame[column].to_numpy()
        if column != "int3":
            assert np.array_equal(recomputed, own), column
            continue
        # the paper machine's PI integrates U3's loop while the valve saturates and the error
        # pulls back; the controller (and so the import) holds it on the bound: the two agree
        # until U3 first saturates in a run
        u3 = frame["U3"].to_numpy()
        first = frame.assign(bound=(u3 <= -1) | (u3 >= 1)).groupby("run_id")["bound"].cummax()
        clean = ~first.to_numpy()
        assert clean.any() and np.array_equal(recomputed[clean], own[clean])


def test_a_derived_column_that_contradicts_the_measurements_is_refused(
    generated, tmp_path, cli
) -> None:
    frame = authors_layout(generated[POLY.id], POLY)
    frame.loc[207, "err_T"] += 1e-3  # run 1, its step 7
    path = tmp_path / "bad.csv"
    frame.to_csv(path, index=False)
    store = tmp_path / "store"
    result = cli(store, "import-data", "--plant-spec", "poly", "--input", str(path), ok=False)
    assert result.exit_code != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "column 'err_T' disagrees with its recomputation" in lines[0]
    assert "run 1, row 208 (line 209)" in lines[0] and "--recompute err_T" in lines[0]
    assert not store.exists() or not any(store.rglob("manifest.json"))
    # asked for, the column is replaced and the manifest says why
    args = ("import-data", "--plant-spec", "poly", "--input", str(path), "--recompute", "err_T")
    data = cli.json_out(cli(store, *args, json=True))
    assert data["recomputed"] == {"err_T": "replaced by its recomputation on request (--recompute)"}
    from hoflon_cli.store import ArtifactStore

    artifact = ArtifactStore(store).resolve(data["artifact"])
    assert artifact.extra["recomputed"] == data["recomputed"]
    assert artifact.config["recompute"] == ["err_T"]


def test_bad_layouts_steps_and_recompute_names_are_one_line(generated, tmp_path) -> None:
    frame = generated[POLY.id]
    assert layouts(POLY) == ("authors-poly", "hoflon")
    path = tmp_path / "own.csv"
    frame.to_csv(path, index=False)
    with pytest.raises(DatasetError, match="not a log layout of polymerization-cstr"):
        import_log(POLY, path, layout="authors-paper")
    with pytest.raises(
        DatasetError, match="has no column 'A' \\(the authors' poly layout: run_id, time"
    ):
        import_log(POLY, path, layout="authors-poly")
    with pytest.raises(DatasetError, match="--recompute u_I: not a derived column"):
        import_log(POLY, path, recompute=["u_I"])
    broken = frame.copy()
    broken.loc[205, "step"] = 9
    broken.to_csv(path, index=False)
    with pytest.raises(DatasetError, match="column 'step' at run 1, row 206 .*: 9 where step 5"):
        import_log(POLY, path)
    shuffled = pd.concat(
        [frame[frame.run_id == 0], frame[frame.run_id == 1], frame[frame.run_id == 0]]
    )
    shuffled.to_csv(path, index=False)
    with pytest.raises(DatasetError, match="run 0 appears again after other runs"):
        import_log(POLY, path)


@pytest.mark.parametrize(
    ("plant", "log"), [("poly", POLY_LOG), ("paper", PAPER_LOG)], ids=["poly", "paper"]
)
def test_the_authors_files_train_and_control_end_to_end(plant, log, tmp_path, cli) -> None:
    store = tmp_path / "store"
    data = cli.json_out(
        cli(store, "import-data", "--plant-spec", plant, "--input", str(log), json=True)
    )
    for kind in ("critic", "aae", "iql"):
        cli(store, f"train-{kind}", "--plant", plant, "--profile", "small")
    for strategy in ("hoflon", "iql"):
        result = cli(
            store, "control", "--plant", plant, "--policy", strategy, "--episodes", "1",
            "--steps", "5", "--profile", "small", json=True,
        )  # fmt: skip
        out = cli.json_out(result)
        assert out["artifacts"]["dataset"] == data["artifact"] and out["metrics"]["n_not_ok"] == 0
