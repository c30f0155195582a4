"""``hoflon tune`` on the toy store: validation episodes only, one study whatever the workers,
resuming equals one run, the chosen settings round-trip through ``control --config``, and bad
spaces or options fail in one line storing nothing."""

from __future__ import annotations

import math
import shlex
import sys
from pathlib import Path

import pandas as pd
import pytest

from hoflon_cli.plants import PAPER, POLY
from hoflon_cli.store import ArtifactStore

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

TOY = {"episodes": 2, "steps": 10, "profile": "small", "batch_size": 2, "startup_trials": 2}
"""Two validation episodes of 10 steps a trial; TPE takes over after the first batch."""
ARGS = ("--plant", "paper", "--episodes", "2", "--steps", "10", "--profile", "small",
        "--batch-size", "2", "--startup-trials", "2")  # fmt: skip

SPACE = """
[control.w_ae]
type = "float"
low = 0.01
high = 10.0
log = true

[control.w_du]
type = "float"
low = 1.0
high = 20.0

[control.batched.refine_rounds]
type = "int"
low = 1
high = 3

[control.warm_start]
type = "categorical"
choices = [true, false]
"""


@pytest.fixture
def space(tmp_path: Path) -> Path:
    path = tmp_path / "space.toml"
    path.write_text(SPACE, encoding="utf-8")
    return path


def _tune(store: Path, **kwargs):
    from hoflon_cli.jobs.tune import tune

    return tune(ArtifactStore(store), PAPER, **{**TOY, **kwargs})


def _payload(result, name: str) -> bytes:
    return (result.artifact.path / name).read_bytes()


def test_jobs_1_and_jobs_2_give_the_same_study(store: Path, space: Path) -> None:
    one = _tune(store, space=space, trials=4, jobs=1)
    two = _tune(store, space=space, trials=4, jobs=2)
    for name in ("trials.parquet", "episodes.parquet", "config.toml", "summary.json"):
        assert _payload(one, name) == _payload(two, name), name
    table = one.trials
    assert list(table["trial"]) == [0, 1, 2, 3] and list(table["batch"]) == [0, 0, 1, 1]
    assert table["control.w_ae"].nunique() == 4  # four different settings, not one repeated
    assert table["control.w_ae"].between(0.01, 10.0).all()
    assert set(table["control.batched.refine_rounds"]) <= {1, 2, 3}
    assert (table["state"] == "complete").all()
    assert table["reward_mean"].nunique() > 1  # the settings change the reward
    best = one.best
    assert best["reward_mean"] == table["reward_mean"].max()
    other_seed = _tune(store, space=space, trials=2, jobs=1, seed=1)
    assert list(other_seed.trials["control.w_ae"]) != list(table["control.w_ae"][:2])


def test_resuming_gives_the_trials_of_one_run(store: Path, space: Path) -> None:
    whole = _tune(store, space=space, trials=5)
    first = _tune(store, space=space, trials=3)  # stops inside batch 1 (trial 2 of 2, 3)
    # the same episodes, steps and batches as stored may be repeated; a profile may not
    resumed = _tune(store, trials=2, resume=first.artifact.id, profile=None)
    assert len(resumed.trials) == 5 and resumed.n_new == 2
    for name in ("trials.parquet", "episodes.parquet", "config.toml", "summary.json"):
        assert _payload(whole, name) == _payload(resumed, name), name
    assert first.artifact.id in resumed.artifact.parents
    assert resumed.artifact.config["command"] == whole.artifact.config["command"]
    assert "--trials 5" in resumed.artifact.config["command"]


def test_a_resumed_study_keeps_its_settings(store: Path, space: Path, cli) -> None:
    first = _tune(store, space=space, trials=1)
    result = cli(store, "tune", "--plant", "paper", "--trials", "1", "--resume",
                 first.artifact.id, "--episodes", "3", ok=False)  # fmt: skip
    assert result.exit_code != 0
    assert "--episodes 3 differs from the study's 2" in result.output
    result = cli(store, "tune", "--plant", "paper", "--trials", "1", "--resume",
                 first.artifact.id, "--space", str(space), ok=False)  # fmt: skip
    assert result.exit_code != 0 and "drop --space" in result.output
    assert len(ArtifactStore(store).list(kind="tuning")) == 1


def test_tune_never_draws_an_evaluation_seed(store: Path, space: Path, monkeypatch) -> None:
    from hoflon_cli.control.controller import HoflonController
    from hoflon_cli.evaluate import closed_loop
    from hoflon_cli.jobs.control import control_settings
    from hoflon_cli.jobs.models import load_critic_and_aae, resolve_models
    from hoflon_cli.jobs.tune_space import apply_settings

    purposes: list[str] = []
    original = closed_loop.episode_seeds

    def recording(seed, n_episodes, purpose="evaluation"):
        purposes.append(purpose)
        return original(seed, n_episodes, purpose)

    monkeypatch.setattr(closed_loop, "episode_seeds", recording)
    result = _tune(store, space=space, trials=3, jobs=1)
    assert purposes == ["validation"] * 3  # one call per trial, none for evaluation
    monkeypatch.setattr(closed_loop, "episode_seeds", original)
    # and the stored rewards are those of the validation episodes, not the evaluation ones
    first = result.trials.iloc[0]
    settings = apply_settings(
        control_settings(PAPER, "hoflon", profile="small"),
        {name: first[name].item() if hasattr(first[name], "item") else first[name]
         for name in result.best["settings"]},
    )  # fmt: skip
    models = resolve_models(ArtifactStore(store), PAPER.spec, "hoflon")
    agent = HoflonController(PAPER, *load_critic_and_aae(PAPER, models), settings)
    episodes = pd.read_parquet(result.artifact.path / "episodes.parquet")
    stored = episodes[episodes["trial"] == 0]["cumulative_reward"].tolist()
    for purpose, equal in (("validation", True), ("evaluation", False)):
        rollout = closed_loop.evaluate(PAPER, agent, 2, 0, n_steps=10, purpose=purpose)
        assert (rollout.episodes["cumulative_reward"].tolist() == stored) is equal, purpose


def test_the_chosen_settings_round_trip_through_control(
    store: Path, space: Path, cli, tmp_path: Path
) -> None:
    from hoflon_cli.config import config_to_dict, load_config
    from hoflon_cli.control.config import ControlConfig
    from hoflon_cli.jobs.control import control_settings
    from hoflon_cli.jobs.tune import replay_study
    from hoflon_cli.jobs.tune_space import apply_settings, file_settings, load_space

    written = tmp_path / "tuned.toml"
    data = cli.json_out(cli(store, "tune", *ARGS, "--space", str(space), "--trials", "3",
                            "--write-config", str(written), json=True))  # fmt: skip
    art = ArtifactStore(store).resolve(data["artifact"])
    assert written.read_bytes() == (art.path / "config.toml").read_bytes()
    base = control_settings(PAPER, "hoflon", profile="small")
    best = file_settings(apply_settings(base, data["best"]["settings"]))
    # no --profile here: the file holds the whole [control] table the best trial ran with
    assert load_config(ControlConfig, PAPER, "control", path=written) == best
    rollout = cli.json_out(cli(store, "control", "--plant", "paper", "--config", str(written),
                               "--episodes", "1", "--steps", "5", json=True))  # fmt: skip
    control = ArtifactStore(store).resolve(rollout["artifact"]).config["control"]
    assert control == config_to_dict(best)
    text = written.read_text(encoding="utf-8")
    assert f"Redo: {data['command']}" in text and "hoflon tune --plant paper" in text
    # the stored command redoes the study
    assert "--critic paper-machine/critic/v1 --aae paper-machine/aae/v1" in data["command"]
    redo = cli.json_out(cli(store, *shlex.split(data["command"])[1:], json=True))
    redone = ArtifactStore(store).resolve(redo["artifact"])
    assert (redone.path / "trials.parquet").read_bytes() == (
        art.path / "trials.parquet"
    ).read_bytes()
    # the stored table replays into an Optuna study with the same best trial
    study = replay_study(
        load_space(space, PAPER, base), pd.read_parquet(art.path / "trials.parquet")
    )
    assert study.best_trial.number == data["best"]["trial"]
    assert math.isclose(study.best_value, data["best"]["reward_mean"])


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ("[control.kappa_lcb]\ntype = 'float'\nlow = 0.1\nhigh = 2.0\n",
         "unknown parameter 'control.kappa_lcb' in space.toml: ControlConfig has no setting 'kappa_lcb'"),
        ("[control.critic]\ntype = 'categorical'\nchoices = ['xgb', 'ensemble']\n",
         "unknown parameter 'control.critic'"),
        ("[control.batched.rounds]\ntype = 'int'\nlow = 1\nhigh = 2\n",
         "BatchedSolverConfig has no setting 'rounds'"),
        ("[control.w_ae]\ntype = 'float'\nlow = 5.0\nhigh = 1.0\n",
         "empty range for 'control.w_ae' in space.toml: low 5.0 must be below high 1.0"),
        ("[control.w_ae]\ntype = 'string'\nlow = 1.0\nhigh = 5.0\n", "bad type 'string'"),
        ("[control.batched.refine_rounds]\ntype = 'float'\nlow = 1.0\nhigh = 5.0\n",
         "bad type for 'control.batched.refine_rounds'"),
        ("[control.w_ae]\ntype = 'float'\nlow = 0.0\nhigh = 5.0\nlog = true\n",
         "low must be above 0"),
        ("[control.w_ae]\ntype = 'float'\nlow = -1.0\nhigh = 5.0\n",
         "'control.w_ae' = -1.0 in space.toml is not a valid setting"),
        ("[control.w_ae]\ntype = 'float'\nhigh = 5.0\n", "'control.w_ae' in space.toml needs 'low'"),
        ("[control.corridor]\ntype = 'categorical'\nchoices = [1, 2]\n", "cannot be tuned"),
        ("[control.phi_space]\ntype = 'categorical'\nchoices = ['raw', 'latent']\n",
         "'control.phi_space' = 'latent' in space.toml is not a valid setting"),
        ("[oracle.horizon]\ntype = 'int'\nlow = 2\nhigh = 5\n", "unknown table [oracle]"),
        ("w_ae = 3.0\n", "unknown table [w_ae]"),
        ("[control]\nw_ae = 3.0\n", "'control.w_ae' in space.toml must be a table with a type"),
        ("[control]\n", "space.toml names no parameter"),
        ("[control.w_ae\n", "invalid TOML"),
    ],
)  # fmt: skip
def test_a_bad_space_is_one_line_and_stores_nothing(
    store: Path, cli, tmp_path: Path, table: str, message: str
) -> None:
    path = tmp_path / "space.toml"
    path.write_text(table, encoding="utf-8")
    written = tmp_path / "tuned.toml"
    result = cli(store, "tune", *ARGS, "--space", str(path), "--trials", "2",
                 "--write-config", str(written), ok=False)  # fmt: skip
    assert result.exit_code != 0
    assert message in result.output, result.output
    assert len(result.output.strip().splitlines()) == 1 and "Traceback" not in result.output
    assert ArtifactStore(store).list(kind="tuning") == [] and not written.exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (("--trials", "0"), "--trials must be at least 1"),
        (("--trials", "2", "--batch-size", "0"), "--batch-size must be at least 1"),
        (("--trials", "2", "--write-config", "/nonexistent/dir/x.toml"), "does not exist"),
        (("--trials", "2", "--space", "nowhere.toml"), "config file 'nowhere.toml' does not exist"),
        (("--trials", "2", "--resume", "v9"), "v9"),
        (("--trials", "2", "--scheduler", "tcp://x:1"), "--scheduler goes with --backend dask"),
    ],
)
def test_bad_options_are_one_line_and_store_nothing(store: Path, cli, extra, message) -> None:
    result = cli(store, "tune", *ARGS, *extra, ok=False)
    assert result.exit_code != 0
    assert message in result.output, result.output
    assert "Traceback" not in result.output
    assert ArtifactStore(store).list(kind="tuning") == []


@pytest.mark.parametrize("plant", [POLY, PAPER], ids=["poly", "paper"])
def test_the_shipped_spaces_fit_the_shipped_settings(plant) -> None:
    from hoflon_cli.config import package_defaults
    from hoflon_cli.jobs.control import control_settings
    from hoflon_cli.jobs.tune_space import load_space

    space = load_space(None, plant, control_settings(plant, "hoflon"))
    names = [p.name for p in space.parameters]
    assert {"control.w_ae", "control.w_du"} <= set(names) and "control.w_q" not in names
    shipped = package_defaults(plant.short)["control"]
    for parameter in space.parameters:  # the shipped choice lies inside the searched range
        *tables, key = parameter.path[1:]
        node = shipped
        for table in tables:
            node = node.get(table, {})
        if key in node:
            assert parameter.low <= node[key] <= parameter.high, parameter.name
    text = (
        Path(__file__).parents[2] / "hoflon_cli" / "configs" / f"{plant.short}.toml"
    ).read_text()
    assert f"hoflon tune --plant {plant.short}" in text  # how to redo the choice


def test_failed_trials_are_never_chosen() -> None:
    from hoflon_cli.jobs.tune_study import best_row as _best
    from hoflon_cli.jobs.tune_study import trial_row as _trial_row

    ok = {"run_id": [0, 1], "status": ["ok", "ok"], "cumulative_reward": [10.0, 14.0]}
    one_failed = {
        "run_id": [0, 1],
        "status": ["ok", "failed"],
        "cumulative_reward": [99.0, math.nan],
    }
    rows = [_trial_row(0, 0, {"control.w_du": 1.0}, ok),
            _trial_row(1, 0, {"control.w_du": 2.0}, one_failed)]  # fmt: skip
    assert rows[0]["state"] == "complete" and rows[0]["reward_mean"] == 12.0
    assert rows[0]["reward_median"] == 12.0 and rows[0]["reward_min"] == 10.0
    assert rows[1]["state"] == "failed" and rows[1]["n_not_ok"] == 1
    assert _best(rows)["trial"] == 0
    assert _best(rows[1:]) is None


def test_the_config_file_reads_back_exactly() -> None:
    from hoflon_cli.jobs.tune_space import control_toml

    values = {
        "w_q": 6.0, "w_ae": 1e-05, "w_du": 0.1 + 0.2, "big": 1e20, "n": 3, "flag": False,
        "name": 'raw "quoted"', "corridor": [0.04, 1.0], "empty": [], "skipped": None,
        "batched": {"refine_rounds": 2, "cloud_radii": [0.1, 0.02], "warp": "critic"},
    }  # fmt: skip
    text = control_toml(values, ["a header line"])
    assert text.startswith("# a header line\n")
    read = tomllib.loads(text)["control"]
    assert read == {k: v for k, v in values.items() if v is not None}


@pytest.mark.slow
def test_the_dask_backend_gives_the_same_study(store: Path, space: Path) -> None:
    pytest.importorskip("dask.distributed")
    local = _tune(store, space=space, trials=2)
    dask = _tune(store, space=space, trials=2, jobs=2, backend="dask")
    assert _payload(local, "trials.parquet") == _payload(dask, "trials.parquet")
    assert dask.artifact.extra["backend"] == "dask"


def test_kappa_is_a_setting_a_space_may_search(tmp_path) -> None:
    from hoflon_cli.jobs.control import control_settings
    from hoflon_cli.jobs.tune_space import apply_settings, load_space

    path = tmp_path / "space.toml"
    path.write_text("[control.kappa]\ntype = 'float'\nlow = 0.0\nhigh = 2.0\n")
    base = control_settings(POLY, "hoflon")
    space = load_space(str(path), POLY, base)
    assert [p.name for p in space.parameters] == ["control.kappa"]
    assert apply_settings(base, {"control.kappa": 1.5}).kappa == 1.5
