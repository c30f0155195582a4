"""The data-scaling sweep (``benchmarks/bench_data_scaling.py``) at toy size, its ``scaling``
artifact and the report's section "How much data is enough".

One sweep of the poly plant (4 and 10 runs, the ``small`` profile, one evaluation episode of
10 steps) is shared by the module's tests.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pandas as pd
import pytest

from hoflon_cli.data.io import DATASET_FILE, read_dataset
from hoflon_cli.jobs.report import report
from hoflon_cli.jobs.scaling import load_scaling, newest_scaling, record_scaling, scaling_commit
from hoflon_cli.jobs.store import open_store
from hoflon_cli.plants import POLY
from hoflon_cli.report.scaling import SCALING_FIGURE, SCALING_FILE

BENCH_FILE = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_data_scaling.py"
RUNS = [4, 10]


def _load_bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("hoflon_bench_data_scaling", BENCH_FILE)
    assert spec is not None and spec.loader is not None, BENCH_FILE
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


bench = _load_bench()


@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any], list[str]]:
    """(store root, results, artifact ids) of one toy sweep."""
    root = tmp_path_factory.mktemp("scaling") / "store"
    results, made = bench.sweep(
        open_store(root), POLY, RUNS, seed=0, episodes=1, profile="small", steps=10,
        say=lambda text: None,
    )  # fmt: skip
    return root, results, made


def test_the_sweep_returns_one_point_per_run_count(swept) -> None:
    _, results, made = swept
    assert results["plant"] == POLY.spec.id and results["runs"] == RUNS
    assert [p["n_runs"] for p in results["points"]] == RUNS
    for point in results["points"]:
        assert set(point["artifacts"]) == {
            "dataset", "critic", "aae", "iql", "rollout_hoflon", "rollout_iql"
        }  # fmt: skip
        for strategy in ("hoflon", "iql"):
            reward = point[strategy]
            assert reward["n_episodes"] == 1 and reward["n_ok"] == 1
            assert reward["lowest"] == reward["median"] == reward["mean"]  # one episode
            assert reward["n_below_logged_median"] in (0, 1)
        assert point["logged"]["median"] <= point["logged"]["best"]
        assert isinstance(point["critic"]["r2_holdout_runs"], float)
        assert {"generate", "critic", "aae", "iql", "hoflon_episodes", "iql_episodes",
                "total"} <= set(point["seconds"])  # fmt: skip
    assert len(made) == 6 * len(RUNS) and len(set(made)) == len(made)


def test_the_datasets_are_nested(swept) -> None:
    root, results, _ = swept
    store = open_store(root)
    small, large = (
        read_dataset(store.resolve(p["artifacts"]["dataset"]).file(DATASET_FILE), POLY.spec)[0]
        for p in results["points"]
    )
    assert small["run_id"].nunique() == 4 and large["run_id"].nunique() == 10
    pd.testing.assert_frame_equal(small, large[large["run_id"] < 4].reset_index(drop=True))
    assert results["nested"] and all(p["prefix_of_largest"] for p in results["points"])


def test_a_small_dataset_holds_out_a_fraction_instead_of_crashing(swept) -> None:
    _, results, _ = swept
    four, ten = results["points"]
    # the small profile holds out 2 runs: more than ceil(0.2 * 4), exactly a fifth of 10
    assert all(entry["override"] for entry in four["holdout"].values())
    assert four["holdout"]["critic"]["holdout_fraction"] == bench.MAX_HOLDOUT_SHARE
    assert (four["critic"]["n_train_runs"], four["critic"]["n_test_runs"]) == (3, 1)
    assert not any(entry["override"] for entry in ten["holdout"].values())
    assert (ten["critic"]["n_train_runs"], ten["critic"]["n_test_runs"]) == (8, 2)


def test_the_artifact_round_trips_and_the_report_shows_it(swept) -> None:
    root, results, made = swept
    store = open_store(root)
    before = report(store, POLY)
    assert before.summary["scaling"] is None
    assert "How much data is enough" not in before.markdown_path.read_text()

    recorded = record_scaling(scaling_commit(store, POLY), POLY, results, parents=made)
    artifact = newest_scaling(store, POLY)
    assert artifact is not None and artifact.id == recorded.artifact.id
    assert {SCALING_FILE, SCALING_FIGURE} <= set(artifact.files)
    assert load_scaling(artifact) == json.loads(json.dumps(results))
    assert set(artifact.parents) == set(made)

    after = report(store, POLY)
    section = after.summary["scaling"]
    assert section["artifact"] == artifact.id
    assert [row["n_runs"] for row in section["rows"]] == RUNS
    markdown = after.markdown_path.read_text()
    assert "## How much data is enough" in markdown and "HOFLON < logged median" in markdown
    assert (
        f"]({SCALING_FIGURE})" in markdown and "N = 4: the configured hold-out (2 runs)" in markdown
    )
    assert after.artifact.file(SCALING_FIGURE).read_bytes()[:4] == b"\x89PNG"
    assert artifact.id in after.artifact.parents
    assert SCALING_FIGURE in after.artifact.extra["figures"]
    assert after.html_path.read_text().count("data:image/png;base64,") == (
        len(after.summary["figures"]) + 1
    )


def test_the_command_records_into_another_store_and_deletes_its_own(tmp_path, capsys) -> None:
    target = tmp_path / "artifacts"
    args = ["--plants", "poly", "--runs", "3", "--episodes", "1", "--profile", "small",
            "--steps", "5", "--out", str(tmp_path), "--report-store", str(target)]  # fmt: skip
    assert bench.main(args) == 0
    out = json.loads(capsys.readouterr().out)
    entry = out["plants"]["poly"]
    assert out["store"] == "temporary (deleted)"
    assert Path(entry["figure"]) == tmp_path / "data_scaling_poly.png"
    assert Path(entry["figure"]).read_bytes()[:4] == b"\x89PNG"
    artifact = newest_scaling(open_store(target), POLY)
    assert artifact is not None and artifact.id == entry["artifact"]
    assert artifact.parents == []  # the sweep's artifacts were in the deleted store
    assert len(artifact.extra["sweep_artifacts"]) == 6
    assert load_scaling(artifact)["points"][0]["n_runs"] == 3


def test_the_terminal_report_shows_the_scaling_table(swept, cli) -> None:
    root, results, made = swept
    store = open_store(root)
    if newest_scaling(store, POLY) is None:
        record_scaling(scaling_commit(store, POLY), POLY, results, parents=made)
    output = cli(root, "report", "--plant", "poly").output
    assert "how much data is enough" in output
    table = output[output.index("how much data is enough") :]
    assert "HOFLON median" in table and "critic R²" in table
    for n_runs in RUNS:
        assert any(line.split()[:1] == [str(n_runs)] for line in table.splitlines())
