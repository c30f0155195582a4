"""``hoflon tune`` when things go wrong: a trial that raises is a failed trial (the study goes
on), Ctrl-C keeps the finished batches and says how to resume, every trial failing with
``--write-config`` is an error, bad choices are one line, and the redo command is quoted."""

from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path

import pandas as pd
import pytest

from hoflon_cli.errors import HoflonError
from hoflon_cli.plants import PAPER
from hoflon_cli.store import ArtifactStore

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

TOY = {"episodes": 2, "steps": 10, "profile": "small", "batch_size": 2, "startup_trials": 2}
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
"""


@pytest.fixture
def space(tmp_path: Path) -> Path:
    path = tmp_path / "space.toml"
    path.write_text(SPACE, encoding="utf-8")
    return path


def _tune(store: Path, **kwargs):
    from hoflon_cli.jobs.tune import tune

    return tune(ArtifactStore(store), PAPER, **{**TOY, **kwargs})


def _patch_evaluate(monkeypatch, fail):
    """Make ``evaluate`` call ``fail(call_number, controller)`` first (it may raise)."""
    from hoflon_cli.evaluate import closed_loop

    original = closed_loop.evaluate
    calls = []

    def evaluate(plant, controller, *args, **kwargs):
        calls.append(1)
        fail(len(calls), controller)
        return original(plant, controller, *args, **kwargs)

    monkeypatch.setattr(closed_loop, "evaluate", evaluate)
    return calls


def _solver_blows_up_at_high_w_du(call, controller):
    if controller.config.w_du > 10.0:
        raise RuntimeError("solver blew up\nat iteration 3")


def test_a_trial_that_raises_is_a_failed_trial(store: Path, space: Path, monkeypatch) -> None:
    from hoflon_cli.control.config import ControlConfig
    from hoflon_cli.jobs.tune import replay_study
    from hoflon_cli.jobs.tune_space import load_space

    _patch_evaluate(monkeypatch, _solver_blows_up_at_high_w_du)
    result = _tune(store, space=space, trials=6)
    table = result.trials
    high = table["control.w_du"] > 10.0
    assert high.any() and (~high).any(), table  # both kinds of trial in this study
    assert (table.loc[high, "state"] == "failed").all()
    assert (table.loc[high, "error"] == "RuntimeError: solver blew up").all()
    assert (table.loc[~high, "state"] == "complete").all()
    assert table.loc[~high, "error"].isna().all()
    assert result.best is not None and result.best["settings"]["control.w_du"] <= 10.0
    assert (result.artifact.path / "config.toml").is_file()
    stored = pd.read_parquet(result.artifact.path / "trials.parquet")
    assert list(stored["error"].fillna("")) == list(table["error"].fillna(""))
    # the sampler is told those trials failed: no value is fed to it
    study = replay_study(load_space(space, PAPER, ControlConfig()), stored)
    states = [t.state.name for t in study.trials]
    assert states == ["FAIL" if h else "COMPLETE" for h in high]
    # the same settings fail the same way: the same study again, byte for byte
    again = _tune(store, space=space, trials=6)
    for name in ("trials.parquet", "episodes.parquet", "summary.json"):
        assert (again.artifact.path / name).read_bytes() == (
            result.artifact.path / name
        ).read_bytes()


def test_settings_that_make_no_config_are_a_failed_trial() -> None:
    from hoflon_cli.control.config import ControlConfig
    from hoflon_cli.jobs.tune_study import build_settings

    settings, reason = build_settings(ControlConfig(), {"control.w_du": -1.0})
    assert settings is None and reason.startswith("ConfigError: ") and "\n" not in reason
    settings, reason = build_settings(ControlConfig(), {"control.w_du": 2.0})
    assert settings.w_du == 2.0 and reason is None


@pytest.mark.parametrize("interrupt", [KeyboardInterrupt, SystemExit])
def test_an_interrupt_inside_a_trial_is_not_caught(monkeypatch, interrupt) -> None:
    from hoflon_cli.control import controller
    from hoflon_cli.evaluate import closed_loop
    from hoflon_cli.jobs.tune_study import run_trial

    def stop(*args, **kwargs):
        raise interrupt()

    monkeypatch.setattr(controller, "HoflonController", lambda *args: None)
    monkeypatch.setattr(closed_loop, "evaluate", stop)
    with pytest.raises(interrupt):
        run_trial(PAPER, None, None, None, 2, 0, 10)


def _interrupt_at(call_number):
    def fail(call, controller):
        if call == call_number:
            raise KeyboardInterrupt

    return fail


def test_ctrl_c_keeps_the_finished_batches(store: Path, space: Path, cli, monkeypatch) -> None:
    whole = _tune(store, space=space, trials=5)
    _patch_evaluate(monkeypatch, _interrupt_at(4))  # batch 0 (trials 0, 1) done, 1 begun
    result = cli(store, "tune", *ARGS, "--space", str(space), "--trials", "5", ok=False)
    assert result.exit_code == 130
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.output, result.output
    assert "kept the 2 trials of the finished batches" in lines[0]
    tunings = ArtifactStore(store).list(kind="tuning")
    assert len(tunings) == 2
    kept = max(tunings, key=lambda a: a.version)
    summary = json.loads((kept.path / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["n_trials"] == 2
    assert len(pd.read_parquet(kept.path / "trials.parquet")) == 2
    assert json.loads((whole.artifact.path / "summary.json").read_text())["interrupted"] is False
    command = lines[0].split(": ", 1)[1].split("left: ", 1)[1]
    words = shlex.split(command)
    assert words[:3] == ["hoflon", "--store", str(store.resolve())]
    assert words[3:] == ["tune", "--plant", "paper", "--resume", kept.id, "--trials", "3"]
    monkeypatch.undo()
    resumed = cli.json_out(cli(store, *words[3:], json=True))
    done = ArtifactStore(store).resolve(resumed["artifact"])
    assert (done.path / "trials.parquet").read_bytes() == (
        whole.artifact.path / "trials.parquet"
    ).read_bytes()


def test_ctrl_c_before_a_batch_finished_stores_nothing(
    store: Path, space: Path, cli, monkeypatch
) -> None:
    _patch_evaluate(monkeypatch, _interrupt_at(2))
    result = cli(store, "tune", *ARGS, "--space", str(space), "--trials", "4", ok=False)
    assert result.exit_code == 130
    assert result.output.strip() == (
        "interrupted before a batch of trials finished: nothing stored"
    )
    assert ArtifactStore(store).list(kind="tuning") == []


def test_every_trial_failed_with_write_config_is_an_error(
    store: Path, space: Path, cli, monkeypatch, tmp_path: Path
) -> None:
    def always(call, controller):
        raise FloatingPointError("nan in the objective")

    _patch_evaluate(monkeypatch, always)
    written = tmp_path / "tuned.toml"
    written.write_text("# an earlier run\n", encoding="utf-8")
    result = cli(store, "tune", *ARGS, "--space", str(space), "--trials", "2",
                 "--write-config", str(written), ok=False)  # fmt: skip
    assert result.exit_code != 0
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.output, result.output
    assert "no trial finished" in lines[0] and f"{written} was not written" in lines[0]
    assert written.read_text(encoding="utf-8") == "# an earlier run\n"
    (stored,) = ArtifactStore(store).list(kind="tuning")  # kept, so it can be resumed
    assert (pd.read_parquet(stored.path / "trials.parquet")["state"] == "failed").all()


@pytest.mark.parametrize(
    "choices", ["[[1.0, 2.0], [3.0]]", "[{a = 1.0}, {a = 2.0}]"], ids=["lists", "tables"]
)
def test_non_scalar_choices_are_one_line(store: Path, cli, tmp_path: Path, choices) -> None:
    path = tmp_path / "space.toml"
    path.write_text(f"[control.w_ae]\ntype = 'categorical'\nchoices = {choices}\n")
    result = cli(store, "tune", *ARGS, "--space", str(path), "--trials", "2", ok=False)
    assert result.exit_code != 0
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.output, result.output
    assert "the choices of 'control.w_ae' in space.toml must be numbers" in lines[0]
    assert ArtifactStore(store).list(kind="tuning") == []


def test_the_redo_command_is_quoted_with_absolute_paths(
    store: Path, tmp_path: Path, monkeypatch
) -> None:
    folder = tmp_path / "my runs"
    folder.mkdir()
    (folder / "space.toml").write_text(SPACE, encoding="utf-8")
    (folder / "base.toml").write_text("[control]\nw_q = 6.0\n", encoding="utf-8")
    monkeypatch.chdir(folder)
    result = _tune(store, space="space.toml", config_path=Path("base.toml"), trials=1)
    command = result.artifact.config["command"]
    words = shlex.split(command)
    assert words[words.index("--space") + 1] == str((folder / "space.toml").resolve())
    assert words[words.index("--config") + 1] == str((folder / "base.toml").resolve())
    assert shlex.join(words) == command
    assert f"Redo: {command}" in (result.artifact.path / "config.toml").read_text()


def test_config_toml_sets_every_settled_weight(store: Path, space: Path) -> None:
    from hoflon_cli.jobs.tune_space import apply_settings

    result = _tune(store, space=space, trials=1)
    written = tomllib.loads((result.artifact.path / "config.toml").read_text())["control"]
    # unset (None) in the base: left out, a --profile or --config setting them would win
    assert {"settled_w_q", "settled_w_ae", "settled_w_du"} <= set(written)
    from hoflon_cli.control.config import control_config_from_dict
    from hoflon_cli.jobs.control import control_settings

    best = apply_settings(control_settings(PAPER, "hoflon", profile="small"),
                          result.best["settings"])  # fmt: skip
    read = control_config_from_dict(written)
    assert read.settled == best.settled and read.transient == best.transient


def test_resume_refuses_a_model_or_base_option_even_when_identical(
    store: Path, space: Path, cli
) -> None:
    first = _tune(store, space=space, trials=1)
    result = cli(store, "tune", "--plant", "paper", "--trials", "1", "--resume",
                 first.artifact.id, "--profile", "small", ok=False)  # fmt: skip
    assert result.exit_code != 0 and "drop --profile" in result.output


def test_help_names_no_setting_the_shipped_spaces_keep_fixed(cli, store: Path) -> None:
    result = cli(store, "tune", "--help")
    assert "Search w_Q" not in result.output and "w_Q stays fixed" in result.output
    assert "Search the [control] settings" in result.output


def test_one_dask_helper_for_run_chunks_and_tune(store: Path, space: Path, monkeypatch) -> None:
    from hoflon_cli.parallel import dask_scheduler, run_chunks

    with dask_scheduler(2, "tcp://somewhere:8786") as address:  # given: no cluster started
        assert address == "tcp://somewhere:8786"
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # as if not installed
    for call in (
        lambda: list(run_chunks(print, [()], backend="dask")),
        lambda: _tune(store, space=space, trials=1, backend="dask"),
    ):
        with pytest.raises(HoflonError, match=r"pip install 'hoflon\[distributed\]'"):
            call()
    assert ArtifactStore(store).list(kind="tuning") == []
