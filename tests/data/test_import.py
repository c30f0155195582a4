"""hoflon import-data: a historian log checked against a plant description, or an authors' CSV."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.data.importer import import_log, normalize_unit
from hoflon_cli.errors import DatasetError, PlantError
from hoflon_cli.jobs.importing import import_data
from hoflon_cli.jobs.store import open_store
from hoflon_cli.plants import PAPER, POLY
from hoflon_cli.plants.description import DESCRIPTION_KEY, load_description, parse_description
from hoflon_cli.plants.registry import REGISTRY

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "historian_plant.toml"


@pytest.fixture(scope="module")
def description():
    return load_description(EXAMPLE)


@pytest.fixture
def simulated(toy) -> pd.DataFrame:
    """Three full simulated CSTR runs (the toy dataset's first three)."""
    frame = toy["poly"].frame
    runs = frame[frame["run_id"] < 3].reset_index(drop=True)
    assert runs["run_id"].nunique() == 3 and len(runs) == 600
    return runs


def historian(frame: pd.DataFrame, description) -> pd.DataFrame:
    """The simulated runs as a historian holds them: tags, physical units, batches, times."""
    log = pd.DataFrame({"BATCH_ID": [f"B{r:03d}" for r in frame["run_id"]]})
    start = pd.Timestamp("2026-01-05T00:00:00Z")
    stamps = start + pd.to_timedelta(frame["run_id"] * 30, unit="D")
    stamps = stamps + pd.to_timedelta(frame["step"] * 1800, unit="s")
    log["TIMESTAMP"] = stamps.dt.strftime("%Y-%m-%dT%H:%M:%SZ")
    for s in description.signals:
        log[s.tag] = s.signal().to_physical(frame[s.name].to_numpy())
    return log


def write_csv(log: pd.DataFrame, path: Path, units: dict[str, str] | None = None) -> Path:
    with path.open("w", newline="") as handle:
        handle.write(",".join(log.columns) + "\n")
        if units is not None:
            handle.write(",".join(units.get(c, "") for c in log.columns) + "\n")
        log.to_csv(handle, index=False, header=False)
    return path


def units_of(description) -> dict[str, str]:
    return {s.tag: s.unit for s in description.signals}


def test_historian_csv_imports_to_the_simulators_own_dataset(tmp_path, description, simulated):
    path = write_csv(historian(simulated, description), tmp_path / "log.csv", units_of(description))
    imported = import_log(description, path)
    assert list(imported.frame.columns) == list(POLY.spec.columns)
    for column in simulated.columns:  # scaling, errors, integrators and reward all rebuilt
        np.testing.assert_allclose(imported.frame[column], simulated[column], rtol=0, atol=1e-9)
    assert [e["episode"] for e in imported.episodes] == ["B000", "B001", "B002"]
    assert imported.units["R101_TI_101.PV"] == "K"
    assert imported.metadata["plant_description"]["plant"]["name"] == "r101-reactor"


def test_units_in_the_header_and_parquet_metadata(tmp_path, description, simulated):
    import pyarrow as pa
    import pyarrow.parquet as pq

    log = historian(simulated, description)
    units = units_of(description)
    header = log.rename(columns={t: f"{t} [{u}]" for t, u in units.items()})
    header = header.rename(columns={"R101_AI_MONOMER.PV [kg/m3]": "R101_AI_MONOMER.PV [kg / m^3]"})
    imported = import_log(description, write_csv(header, tmp_path / "h.csv"))
    assert imported.units["R101_AI_MONOMER.PV"] == "kg / m^3"
    assert normalize_unit("kg/m³") == normalize_unit("kg / m^3") == "kg/m3"
    table = pa.Table.from_pandas(log, preserve_index=False)
    fields = [
        f.with_metadata({"unit": units[f.name]}) if f.name in units else f for f in table.schema
    ]
    table = table.cast(pa.schema(fields))
    pq.write_table(table, tmp_path / "log.parquet")
    imported = import_log(description, tmp_path / "log.parquet")
    np.testing.assert_allclose(imported.frame["T"], simulated["T"], atol=1e-12)
    bad = table.cast(
        pa.schema(
            [
                f.with_metadata({"unit": "degC"}) if f.name == "R101_TI_101.PV" else f
                for f in table.schema
            ]
        )
    )
    pq.write_table(bad, tmp_path / "bad.parquet")
    with pytest.raises(DatasetError, match=r"column 'R101_TI_101.PV' .* 'degC' \(field metadata\)"):
        import_log(description, tmp_path / "bad.parquet")


def corrupt(tmp_path, description, simulated, edit) -> str:
    log = historian(simulated, description)
    units = units_of(description)
    edit(log, units)
    path = write_csv(log, tmp_path / "bad.csv", units)
    with pytest.raises(DatasetError) as info:
        import_log(description, path)
    message = str(info.value)
    assert "\n" not in message and message.startswith("bad.csv")
    return message


def test_a_unit_contradicting_the_description_names_the_column(tmp_path, description, simulated):
    message = corrupt(
        tmp_path,
        description,
        simulated,
        lambda log, units: units.update({"R101_TI_101.PV": "degC"}),
    )
    assert "column 'R101_TI_101.PV'" in message and "'degC'" in message
    assert "units row (line 2)" in message and "says 'K'" in message


def test_a_value_out_of_bounds_names_the_column_and_row(tmp_path, description, simulated):
    def hot(log, units):
        log.loc[250, "R101_TI_101.PV"] = 455.0  # above the 450 K bound

    message = corrupt(tmp_path, description, simulated, hot)
    assert "column 'R101_TI_101.PV' (signal T), row 251 (line 253)" in message
    assert "455 K is above the upper bound 450 K" in message

    def valve(log, units):
        log.loc[7, "R101_TIC_301.SP"] = 275.0  # below the coolant range

    message = corrupt(tmp_path, description, simulated, valve)
    assert "column 'R101_TIC_301.SP' (signal u_Tc), row 8 (line 10)" in message
    assert "below the lower bound 280 K" in message


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (
            lambda log, u: log.__setitem__(
                "R101_AI_POLYMER.PV", log["R101_AI_POLYMER.PV"].where(log.index != 40)
            ),
            "column 'R101_AI_POLYMER.PV' (signal P), row 41 (line 43): missing value",
        ),
        (lambda log, u: log.pop("R101_FIC_201.OP"), "has no column 'R101_FIC_201.OP' (signal u_I)"),
        (
            lambda log, u: log.__setitem__(
                "TIMESTAMP", log["TIMESTAMP"].where(log.index != 300, "2027-01-01T00:00:00Z")
            ),
            "column 'TIMESTAMP' (time), row 301 (line 303): gap of",
        ),
        (
            lambda log, u: log.__setitem__(
                "BATCH_ID", log["BATCH_ID"].where(log.index != 500, "B000")
            ),
            "row 501 (line 503): episode 'B000' appears again",
        ),
        (
            lambda log, u: log.__setitem__(
                "R101_AI_MONOMER.PV",
                log["R101_AI_MONOMER.PV"].astype(object).where(log.index != 3, "n/a?"),
            ),
            "row 4 (line 6): 'n/a?' is not a finite number",
        ),
    ],
)
def test_gaps_holes_and_episode_boundaries_are_refused(
    tmp_path, description, simulated, edit, expected
):
    assert expected in corrupt(tmp_path, description, simulated, edit)


def test_a_gap_can_split_an_episode_instead(tmp_path, description, simulated):
    data = description.to_dict()
    data["log"]["on_gap"] = "split"
    splitting = parse_description(data, "split.toml")
    log = historian(simulated, description)
    stamps = pd.to_datetime(log["TIMESTAMP"])
    late = (log.index >= 100) & (log["BATCH_ID"] == "B000")
    log["TIMESTAMP"] = (stamps + pd.to_timedelta(np.where(late, 7200, 0), unit="s")).dt.strftime(
        "%Y-%m-%dT%H:%M:%SZ"
    )
    imported = import_log(splitting, write_csv(log, tmp_path / "gap.csv"))
    assert [(e["episode"], e["n_steps"]) for e in imported.episodes] == [
        ("B000#0", 100),
        ("B000#1", 100),
        ("B001", 200),
        ("B002", 200),
    ]
    assert imported.frame["run_id"].nunique() == 4


def test_a_built_in_plants_own_columns_import_as_the_hoflon_layout(tmp_path, simulated, toy):
    simulated.to_csv(tmp_path / "poly.csv")  # with the pandas index column
    imported = import_log(POLY, tmp_path / "poly.csv")
    pd.testing.assert_frame_equal(imported.frame, simulated, check_exact=False, rtol=1e-15)
    assert imported.metadata["source"]["layout"] == "hoflon"
    paper = toy["paper"].frame
    paper.to_csv(tmp_path / "paper.csv", index=False)
    # the paper machine's logged int3 follows the PI's own anti-windup, not the controller's
    imported = import_log(PAPER, tmp_path / "paper.csv", recompute=["int3"])
    assert imported.frame.shape == paper.shape
    simulated.drop(columns="M").to_csv(tmp_path / "no_m.csv", index=False)
    with pytest.raises(DatasetError, match="no column 'M': it is neither in hoflon's poly layout"):
        import_log(POLY, tmp_path / "no_m.csv")


def test_import_data_command_stores_the_plant_for_training(tmp_path, description, simulated, cli):
    store = tmp_path / "store"
    good = write_csv(historian(simulated, description), tmp_path / "log.csv", units_of(description))
    bad_log = historian(simulated, description)
    bad_log.loc[10, "R101_TI_101.PV"] = 600.0
    bad = write_csv(bad_log, tmp_path / "bad.csv", units_of(description))

    result = cli(store, "import-data", "--plant-spec", str(EXAMPLE), "--input", str(bad), ok=False)
    assert result.exit_code != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "column 'R101_TI_101.PV'" in lines[0] and "row 11" in lines[0]
    assert not (store / "r101-reactor").exists()
    units = units_of(description) | {"R101_FIC_201.OP": "L/h"}
    wrong = write_csv(historian(simulated, description), tmp_path / "units.csv", units)
    result = cli(
        store, "import-data", "--plant-spec", str(EXAMPLE), "--input", str(wrong), ok=False
    )
    lines = result.stderr.strip().splitlines()
    assert result.exit_code != 0 and len(lines) == 1
    assert "column 'R101_FIC_201.OP'" in lines[0] and "'L/h' (units row (line 2))" in lines[0]
    assert not (store / "r101-reactor").exists()

    args = ("import-data", "--plant-spec", str(EXAMPLE), "--input", str(good), "--tag", "first")
    data = cli.json_out(cli(store, *args, json=True))
    assert data["artifact"] == "r101-reactor/dataset/v1" and data["n_runs"] == 3
    assert data["layout"] == "description" and data["rows"] == 600
    # the imported plant's name now works as --plant: the description travels in the store
    # (nothing is registered in the process, so this is what a fresh process sees)
    assert "r101-reactor" not in REGISTRY
    args = ("train-critic", "--plant", "r101-reactor", "--profile", "small", "--dataset", "first")
    assert cli.json_out(cli(store, *args, json=True))["artifact"] == "r101-reactor/critic/v1"
    # and a built-in plant's own columns through the same command
    simulated.to_csv(tmp_path / "own.csv", index=False)
    args = ("import-data", "--plant-spec", "poly", "--input", str(tmp_path / "own.csv"))
    data = cli.json_out(cli(store, *args, json=True))
    assert data["artifact"] == "polymerization-cstr/dataset/v1" and data["layout"] == "hoflon"


def test_the_import_job(tmp_path, description, simulated):
    store = open_store(tmp_path / "store")
    log = write_csv(historian(simulated, description), tmp_path / "log.csv", units_of(description))
    result = import_data(store, str(EXAMPLE), log, tag="first")
    assert result.artifact.id == "r101-reactor/dataset/v1" and result.metrics["rows"] == 600
    assert store.resolve("first", kind="dataset", plant="r101-reactor").id == result.artifact.id
    assert result.artifact.extra[DESCRIPTION_KEY] == description.to_dict()
    assert result.imported.description == description
    again = import_data(store, "r101-reactor", log)  # by the name the store now knows
    assert again.artifact.id == "r101-reactor/dataset/v2"
    pd.testing.assert_frame_equal(again.imported.frame, result.imported.frame)
    with pytest.raises(PlantError, match="unknown plant 'r102-reactor'"):
        import_data(store, "r102-reactor", log)
