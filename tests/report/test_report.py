"""hoflon report: table numbers, self-contained HTML, lineage, selection, errors, CLI.

Every artifact is built directly with the store API from small synthetic frames in the plant's
columns, so these tests depend on neither training nor control.
"""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.data.io import DATASET_FILE, write_dataset
from hoflon_cli.errors import HoflonError, StoreError
from hoflon_cli.evaluate.metrics import episode_metrics
from hoflon_cli.jobs.report import gather_inputs, missing_message
from hoflon_cli.jobs.report import report as make_report
from hoflon_cli.plants import PAPER, POLY
from hoflon_cli.report import tables
from hoflon_cli.store import ArtifactStore

N_STEPS = 12


# ------------------------------------------------------------------------------ fake artifacts


def fake_frame(plant, n_runs: int, seed: int, quality: float = 1.0) -> pd.DataFrame:
    """Episodes that approach the set-points, with noise; ``quality`` scales the reward."""
    spec = plant.spec
    rng = np.random.default_rng(seed)
    k = np.tile(np.arange(N_STEPS), n_runs)
    data: dict[str, np.ndarray] = {
        "run_id": np.repeat(np.arange(n_runs), N_STEPS).astype(np.int64),
        "step": k.astype(np.int64),
        "time_min": spec.time_min(k).astype(float),
    }
    n = n_runs * N_STEPS
    approach = 1.0 - np.exp(-k / 3.0)
    for column in spec.columns:
        if column in data:
            continue
        data[column] = rng.uniform(0.1, 0.9, n)
    for error, tracked, setpoint in zip(spec.errors, spec.tracked, spec.setpoint, strict=True):
        data[tracked] = setpoint * approach + rng.normal(0, 0.02, n)
        data[error] = setpoint - data[tracked]
    for signal in spec.actions:
        data[signal.name] = rng.uniform(signal.low, signal.high, n)
    data["reward"] = quality * rng.normal(50.0, 10.0, n)
    return pd.DataFrame(data, columns=list(spec.columns))


def small_png(path: Path, text: str) -> None:
    from matplotlib.figure import Figure

    figure = Figure(figsize=(2, 1.5))
    figure.subplots().set_title(text)
    figure.savefig(path, dpi=40)


def add_dataset(store: ArtifactStore, plant, n_runs: int = 6, seed: int = 0) -> str:
    spec = plant.spec
    frame = fake_frame(plant, n_runs, seed)
    with store.create("dataset", spec.id, config={"n_runs": n_runs, "seed": seed}, seed=seed) as w:
        write_dataset(frame, {"plant": spec.id}, w.path / DATASET_FILE)
        w.metrics["n_runs"] = n_runs
    return w.artifact.id


def add_model(store: ArtifactStore, plant, kind: str, dataset: str) -> str:
    metrics = {
        "critic": {"r2_holdout_runs": 0.91, "r2_train": 0.97, "train_seconds": 3.5},
        "aae": {"test_mse": 1.5e-4, "test_mse_raw": 2.5e-3, "train_seconds": 7.25},
        "iql": {"policy_r2_holdout": {"u_I": 0.8, "u_Tc": 0.7}, "train_seconds": 1.5},
    }[kind]
    with store.create(
        kind, plant.id, config={"lr": 0.1, "depth": 3}, seed=1, parents=[dataset]
    ) as w:
        (w.path / "model.json").write_text("{}")
        if kind == "critic":
            small_png(w.path / "critic_surface.png", "critic surface")
        if kind == "aae":
            small_png(w.path / "aae_reconstruction.png", "aae reconstruction")
        w.metrics.update(metrics)
        w.extra["libraries"] = {"xgboost": "9.9.9", "numpy": "1.0"}
    return w.artifact.id


def add_rollout(
    store: ArtifactStore,
    plant,
    strategy: str,
    *,
    dataset: str | None,
    models: dict[str, str] | None = None,
    n_episodes: int = 5,
    seed: int = 100,
    quality: float = 1.2,
) -> str:
    spec = plant.spec
    models = dict(models or {})
    steps = fake_frame(plant, n_episodes, seed, quality)
    episodes = episode_metrics(steps, spec)
    episodes["status"] = "ok"
    episodes["seed_entropy"] = str(seed)
    episodes["seed_spawn_key"] = episodes["run_id"].astype(str)
    artifacts = dict(models)
    if dataset is not None:
        artifacts["dataset"] = dataset
    parents = list(models.values()) + ([dataset] if dataset else [])
    config = {"strategy": strategy, "n_episodes": n_episodes, "seed": seed, "plant": spec.id}
    extra = {"strategy": strategy, "artifacts": artifacts, "evaluation_seed": seed}
    with store.create("rollout", spec.id, config=config, seed=seed, parents=parents) as w:
        steps.to_parquet(w.path / "steps.parquet")
        episodes.to_parquet(w.path / "episodes.parquet")
        w.extra.update(extra)
        w.metrics["solve_ms"] = {"mean": 30.0, "median": 29.0, "p95": 41.0, "max": 55.0}
    return w.artifact.id


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """A poly store with every kind of artifact and one rollout of each strategy, reported."""
    root = tmp_path_factory.mktemp("store")
    store = ArtifactStore(root)
    dataset = add_dataset(store, POLY)
    critic = add_model(store, POLY, "critic", dataset)
    aae = add_model(store, POLY, "aae", dataset)
    iql = add_model(store, POLY, "iql", dataset)
    ids = {
        "dataset": dataset,
        "critic": critic,
        "aae": aae,
        "iql": iql,
        "hoflon": add_rollout(
            store, POLY, "hoflon", dataset=dataset, models={"critic": critic, "aae": aae}, seed=7
        ),
        "iql_rollout": add_rollout(
            store, POLY, "iql", dataset=dataset, models={"iql": iql}, seed=8
        ),
        "pi": add_rollout(store, POLY, "pi", dataset=None, seed=9, quality=0.9),
    }
    return store, ids, make_report(store, POLY)


def population_stats(values: np.ndarray) -> tuple[float, float]:
    return float(np.mean(values)), float(np.sqrt(np.mean((values - values.mean()) ** 2)))


def recompute(frame: pd.DataFrame, plant) -> pd.DataFrame:
    """Per-episode RMSE and reward straight from the step rows (independent of the package)."""
    spec = plant.spec
    rows = []
    for run_id, block in frame.groupby("run_id"):
        row = {"run_id": run_id, "cumulative_reward": block["reward"].to_numpy().sum()}
        for error in spec.errors:
            row[f"rmse_{error}"] = np.sqrt(np.mean(block[error].to_numpy() ** 2))
        rows.append(row)
    return pd.DataFrame(rows)


# -------------------------------------------------------------------------------------- tables


def test_strategy_row_worked_by_hand() -> None:
    per_episode = pd.DataFrame(
        {
            "run_id": [0, 1],
            "rmse_err_P": [0.1, 0.3],
            "rmse_err_T": [0.002, 0.004],
            "cumulative_reward": [100.0, 300.0],
            "sum_abs_du": [1.0, 3.0],
        }
    )
    row = tables.strategy_row(
        POLY.spec,
        per_episode,
        key="k",
        strategy="hoflon",
        label="HOFLON",
        source="s",
        best_reward=400.0,
    )
    assert row["metrics"]["rmse_err_P"]["mean"] == pytest.approx(0.2)
    assert row["metrics"]["rmse_err_P"]["std"] == pytest.approx(0.1)  # population std
    assert row["metrics"]["cumulative_reward"]["mean"] == pytest.approx(200.0)
    assert row["metrics"]["cumulative_reward"]["std"] == pytest.approx(100.0)
    assert row["reward_ratio_to_best_historical"] == pytest.approx(0.5)
    assert row["median_episode"] == {"run_id": 0, "cumulative_reward": 100.0}  # lower middle
    assert tables.format_mean_std("rmse_err_P", row["metrics"]["rmse_err_P"]) == "0.2000 ± 0.1000"
    assert tables.format_mean_std("cumulative_reward", row["metrics"]["cumulative_reward"]) == (
        "200.0 ± 100.0"
    )


def test_non_finite_episodes_are_excluded_and_counted() -> None:
    per_episode = pd.DataFrame(
        {
            "run_id": [0, 1, 2],
            "rmse_err_P": [0.1, np.nan, 0.3],
            "rmse_err_T": [0.0, 0.0, 0.0],
            "cumulative_reward": [10.0, 20.0, 30.0],
            "sum_abs_du": [0.0, 0.0, 0.0],
        }
    )
    row = tables.strategy_row(
        POLY.spec, per_episode, key="k", strategy="pi", label="PI", source="s", best_reward=0.0
    )
    assert (row["n_episodes"], row["n_excluded"]) == (2, 1)
    assert row["metrics"]["cumulative_reward"]["mean"] == pytest.approx(20.0)
    assert row["reward_ratio_to_best_historical"] is None  # best reward 0: no ratio


def test_paper_rows_quote_the_paper_and_omit_the_broken_reward_column() -> None:
    poly = {r["strategy"]: r for r in tables.paper_rows(POLY.reference)}
    assert poly["hoflon"]["metrics"]["cumulative_reward"] == {"mean": 13044.0, "std": 139.0}
    assert poly["historical"]["metrics"]["rmse_err_P"] == {"mean": 0.222, "std": 0.026}
    paper = {r["strategy"]: r for r in tables.paper_rows(PAPER.reference)}
    assert paper["iql"]["metrics"]["rmse_e3"] == {"mean": 0.300, "std": 0.005}
    assert all(r["metrics"]["cumulative_reward"] is None for r in paper.values())
    _, cells = tables.paper_cells(PAPER.spec, tables.paper_rows(PAPER.reference))
    assert cells[0][-1] == "— (see note)"


# ------------------------------------------------------------------------------------ report


def test_table_numbers_equal_the_rollouts_own_numbers(full) -> None:
    store, ids, report = full
    summary = json.loads(report.artifact.file("summary.json").read_text())
    assert summary == report.summary
    markdown = report.artifact.file("report.md").read_text()
    rows = {row["key"]: row for row in summary["table"]}
    history = pd.read_parquet(store.resolve(ids["dataset"]).file(DATASET_FILE))
    hist = recompute(history, POLY)
    best = hist.loc[hist["cumulative_reward"].idxmax()]
    assert summary["best_historical"]["run_id"] == int(best["run_id"])
    best_reward = float(best["cumulative_reward"])
    sources = {"historical": hist}
    for name in ("hoflon", "iql_rollout", "pi"):
        artifact = store.resolve(ids[name])
        from_steps = recompute(pd.read_parquet(artifact.file("steps.parquet")), POLY)
        from_episodes = pd.read_parquet(artifact.file("episodes.parquet"))
        np.testing.assert_allclose(
            from_steps["cumulative_reward"], from_episodes["cumulative_reward"], rtol=1e-12
        )
        sources[ids[name]] = from_episodes
    for key, per_episode in sources.items():
        row = rows[key]
        assert row["n_episodes"] == len(per_episode)
        for column in ("rmse_err_P", "rmse_err_T", "cumulative_reward"):
            mean, std = population_stats(per_episode[column].to_numpy())
            assert row["metrics"][column]["mean"] == pytest.approx(mean, rel=1e-12)
            assert row["metrics"][column]["std"] == pytest.approx(std, rel=1e-12)
            digits = 4 if column.startswith("rmse") else 1
            assert f"{mean:.{digits}f} ± {std:.{digits}f}" in markdown
        ratio = per_episode["cumulative_reward"].mean() / best_reward
        assert row["reward_ratio_to_best_historical"] == pytest.approx(ratio, rel=1e-12)
        assert f"{ratio:.3f}" in markdown
    assert [row["label"] for row in summary["table"]] == [
        "Historical",
        "IQL",
        "HOFLON",
        "PI closed-loop",
    ]
    assert "The paper's Table 10" in markdown
    assert "13044 ± 139" in markdown  # the paper's numbers beside ours


def test_html_is_self_contained_and_embeds_every_figure(full) -> None:
    _, _, report = full
    text = report.html_path.read_text()
    assert "http://" not in text and "https://" not in text
    assert "<link" not in text and "<script" not in text
    sources = re.findall(r'src="([^"]*)"', text)
    assert sources and all(s.startswith("data:image/png;base64,") for s in sources)
    files = [f["file"] for f in report.summary["figures"]]
    assert {
        "historical.png",
        "median_episodes.png",
        "rmse_boxplot.png",
        "reward_boxplot.png",
    } <= set(files)
    assert {"critic_surface.png", "aae_reconstruction.png"} <= set(files)
    assert len(sources) == len(files)
    embedded = {base64.b64decode(s.split(",", 1)[1]) for s in sources}
    for name in files:
        assert report.artifact.file(name).read_bytes() in embedded
        assert f"]({name})" in report.markdown_path.read_text()


def test_report_parents_list_every_artifact_used(full) -> None:
    _, ids, report = full
    assert set(report.artifact.parents) == set(ids.values())
    assert report.artifact.kind == "report"
    provenance = {a["id"]: a for a in report.summary["provenance"]["artifacts"]}
    assert set(provenance) == set(ids.values())
    assert provenance[ids["critic"]]["seed"] == 1
    assert len(provenance[ids["critic"]]["config_hash"]) == 12
    assert "9.9.9" in report.summary["provenance"]["libraries"]["xgboost"]


def test_diagnostics_come_from_the_model_manifests(full) -> None:
    _, ids, report = full
    diagnostics = report.summary["diagnostics"]
    assert diagnostics["critic"] == [
        {"id": ids["critic"], "r2_holdout_runs": 0.91, "r2_train": 0.97, "train_seconds": 3.5}
    ]
    assert diagnostics["aae"][0]["test_mse"] == 1.5e-4
    assert diagnostics["iql"][0]["policy_r2_holdout"] == {"u_I": 0.8, "u_Tc": 0.7}
    markdown = report.markdown_path.read_text()
    assert "policy hold-out R² u_Tc" in markdown and "| 0.91 |" in markdown


def test_nothing_to_report_names_the_missing_commands(tmp_path) -> None:
    store = ArtifactStore(tmp_path / "store")
    with pytest.raises(HoflonError) as err:
        make_report(store, POLY)
    assert str(err.value) == (
        "nothing to report for poly: no rollout yet — run: hoflon generate-data --plant poly, "
        "then hoflon train-critic --plant poly, then hoflon train-aae --plant poly, then "
        "hoflon control --plant poly --policy hoflon"
    )
    dataset = add_dataset(store, POLY)
    add_model(store, POLY, "critic", dataset)
    add_model(store, POLY, "aae", dataset)
    assert missing_message(store, POLY.spec) == (
        "nothing to report for poly: no rollout yet — run: hoflon control --plant poly "
        "--policy hoflon"
    )
    assert store.list(kind="report") == []


def test_cli_error_is_one_line_and_exits_non_zero(tmp_path, cli) -> None:
    result = cli(tmp_path, "report", "--plant", "poly", ok=False)
    assert result.exit_code != 0
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1
    assert "hoflon generate-data --plant poly" in lines[0]
    assert "hoflon control --plant poly --policy hoflon" in lines[0]


def test_explicit_rollouts_are_selected(tmp_path) -> None:
    store = ArtifactStore(tmp_path)
    dataset = add_dataset(store, POLY)
    first = add_rollout(store, POLY, "hoflon", dataset=dataset, seed=1)
    second = add_rollout(store, POLY, "hoflon", dataset=dataset, seed=2)
    pi = add_rollout(store, POLY, "pi", dataset=dataset, seed=3)
    assert [a.id for a in gather_inputs(store, POLY).rollouts] == [second, pi]
    assert [a.id for a in gather_inputs(store, POLY, ["v1"]).rollouts] == [first]
    inputs = gather_inputs(store, POLY, [first, "v2"])
    assert [a.id for a in inputs.rollouts] == [first, second]
    report = make_report(store, POLY, [first, "v2"])
    assert [r["label"] for r in report.summary["table"]] == [
        "Historical",
        "HOFLON (v1)",
        "HOFLON (v2)",
    ]
    assert set(report.artifact.parents) == {dataset, first, second}
    with pytest.raises(StoreError, match="no rollout artifact 'v9'"):
        gather_inputs(store, POLY, ["v9"])


def test_historical_row_uses_the_rollouts_dataset_not_the_newest(tmp_path) -> None:
    store = ArtifactStore(tmp_path)
    used = add_dataset(store, POLY, seed=0)
    newer = add_dataset(store, POLY, seed=5)
    add_rollout(store, POLY, "pi", dataset=used)
    assert gather_inputs(store, POLY).dataset.id == used != newer
    store2 = ArtifactStore(tmp_path / "other")
    add_dataset(store2, POLY, seed=0)
    newest = add_dataset(store2, POLY, seed=5)
    add_rollout(store2, POLY, "pi", dataset=None)
    inputs = gather_inputs(store2, POLY)
    assert inputs.dataset.id == newest
    assert any("newest" in w for w in inputs.warnings)


def test_inconsistent_episode_file_is_flagged(tmp_path) -> None:
    store = ArtifactStore(tmp_path)
    dataset = add_dataset(store, POLY)
    steps = fake_frame(POLY, 3, 11)
    episodes = episode_metrics(steps, POLY.spec)
    episodes.loc[0, "cumulative_reward"] += 5.0
    with store.create("rollout", POLY.id, config={"strategy": "pi"}, parents=[dataset]) as w:
        steps.to_parquet(w.path / "steps.parquet")
        episodes.to_parquet(w.path / "episodes.parquet")
    report = make_report(store, POLY)
    assert any("cumulative_reward" in w and "differs" in w for w in report.summary["warnings"])
    row = report.summary["table"][1]
    assert row["metrics"]["cumulative_reward"]["mean"] == pytest.approx(
        episodes["cumulative_reward"].mean()
    )


def test_paper_machine_report_notes_the_editing_error(tmp_path) -> None:
    store = ArtifactStore(tmp_path)
    dataset = add_dataset(store, PAPER, n_runs=4)
    add_rollout(store, PAPER, "pi", dataset=dataset, n_episodes=3)
    report = make_report(store, PAPER)
    markdown = report.markdown_path.read_text()
    assert "editing error" in markdown
    assert "10135" in markdown  # named in the note, never as a paper-machine table value
    assert "| 0.119 ± 0.011 | 0.378 ± 0.034 | 0.253 ± 0.024 | — (see note) |" in markdown
    assert report.summary["diagnostics"] == {}
    assert "critic_surface.png" not in [f["file"] for f in report.summary["figures"]]


# ----------------------------------------------------------------------------------------- CLI


def test_cli_report_prints_the_table_and_the_path(tmp_path, cli) -> None:
    store = ArtifactStore(tmp_path)
    dataset = add_dataset(store, POLY)
    add_rollout(store, POLY, "pi", dataset=dataset)
    result = cli(tmp_path, "report", "--plant", "poly")
    assert "Historical" in result.output and "PI closed-loop" in result.output
    assert "polymerization-cstr/report/v1" in result.output
    assert "report.html" in result.output
    data = cli.json_out(cli(tmp_path, "report", "--plant", "poly", "--rollout", "v1", json=True))
    assert data.pop("artifact") == "polymerization-cstr/report/v2"
    path = Path(data.pop("path"))
    assert data == json.loads((path / "summary.json").read_text())
