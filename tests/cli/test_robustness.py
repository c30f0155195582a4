"""Bad input at the command line: every failure is one line, a non-zero exit, and no damage.

The library-level checks live elsewhere (dataset validation: test_io; the store's own hashing,
kill and concurrency: tests/store). Here each bad input goes through the real command (typer's
CliRunner on ``hoflon_cli.cli.main.app``) on a private copy of the session's toy store (the
conftest ``store`` fixture: poly dataset v1 tagged 'baseline', critic, AAE and IQL; paper
dataset, critic, AAE and IQL), and afterwards the store must hold exactly the bytes it held
before and ``store verify`` must pass. The full (command × bad input) matrix through the console
script is ``benchmarks/robustness_matrix.py`` (a fast subset of it: test_robustness_matrix).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import json
import multiprocessing
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from hoflon_cli.cli import main as cli_main
from hoflon_cli.cli.main import app
from hoflon_cli.data.io import write_dataset
from hoflon_cli.errors import PlantError
from hoflon_cli.store import ArtifactStore

POLY = "polymerization-cstr"
PAPER = "paper-machine"
SMALL = ("--profile", "small")
runner = CliRunner()


def hoflon(store: Path | str, *args: str):
    return runner.invoke(app, ["--store", str(store), *args])


def snapshot(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root`` (lock files and ``.tmp/`` aside)."""
    found = {}
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root)
        if rel.parts[0] == ".tmp" or path.name == ".lock" or not path.is_file():
            continue
        found[str(rel)] = hashlib.sha256(path.read_bytes()).hexdigest()
    return found


def assert_clean_failure(
    result, phrase: str, store: Path, before: dict[str, str], damaged: frozenset[str] = frozenset()
) -> None:
    """Non-zero exit, one stderr line naming ``phrase``, no traceback, the store unchanged.

    ``store verify`` then fails for exactly the artifacts the test ``damaged`` on purpose.
    """
    assert result.exit_code not in (0, 1), (result.exit_code, result.output)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error:"), lines
    assert phrase.lower() in lines[0].lower(), lines[0]
    assert "Traceback" not in result.output
    assert snapshot(store) == before
    assert {r.id for r in ArtifactStore(store).verify() if not r.ok} == damaged
    temp = store / ".tmp"
    assert not temp.exists() or list(temp.iterdir()) == []


@pytest.fixture(scope="module")
def good_frame(toy_store: Path) -> pd.DataFrame:
    return pd.read_parquet(toy_store / POLY / "dataset" / "v0001" / "data.parquet")


def slot(store: Path, plant: str, kind: str, version: int = 1) -> Path:
    return store / plant / kind / f"v{version:04d}"


def writable(path: Path) -> Path:
    os.chmod(path, 0o644)
    return path


def replace_consistently(directory: Path, name: str, content: bytes) -> None:
    """Replace a payload file and fix its manifest entry: hashes agree, the content is bad."""
    writable(directory / name).write_bytes(content)
    manifest_path = writable(directory / "manifest.json")
    manifest = json.loads(manifest_path.read_text())
    manifest["files"][name] = {"sha256": hashlib.sha256(content).hexdigest(), "size": len(content)}
    manifest_path.write_text(json.dumps(manifest))


# ------------------------------------------------------------------------------ bad datasets


def _bad_frames(frame: pd.DataFrame) -> dict[str, tuple[pd.DataFrame, dict, str]]:
    nan = frame.copy()
    nan.loc[9, "T"] = np.inf
    gap = frame.drop(index=4).reset_index(drop=True)
    twice = pd.concat([frame, frame[frame.run_id == 1]], ignore_index=True)
    return {
        "missing-column": (frame.drop(columns=["int_err_P"]), {"plant": POLY}, "'int_err_P'"),
        "renamed-column": (frame.rename(columns={"P": "p"}), {"plant": POLY}, "'P'"),
        "text-column": (frame.assign(T=frame["T"].astype(str)), {"plant": POLY}, "'T'"),
        "inf": (nan, {"plant": POLY}, "non-finite"),
        "gap": (gap, {"plant": POLY}, "not contiguous"),
        "duplicated-run": (twice, {"plant": POLY}, "run 1 appears in more than one block"),
        "other-plant": (frame, {"plant": PAPER}, PAPER),
        "newer-schema": (frame, {"plant": POLY, "schema_version": 7}, "schema version 7"),
    }


BAD_FRAME_NAMES = [
    "missing-column",
    "renamed-column",
    "text-column",
    "inf",
    "gap",
    "duplicated-run",
    "other-plant",
    "newer-schema",
]
TRAINERS = ["train-critic", "train-aae", "train-iql"]


@pytest.mark.parametrize("command", TRAINERS)
@pytest.mark.parametrize("bad", BAD_FRAME_NAMES)
def test_bad_dataset_files_fail_in_one_line_for_every_trainer(
    command: str, bad: str, store: Path, good_frame: pd.DataFrame, tmp_path: Path
) -> None:
    frame, meta, phrase = _bad_frames(good_frame)[bad]
    path = tmp_path / f"{bad}.parquet"
    write_dataset(frame, meta, path)
    before = snapshot(store)
    result = hoflon(store, command, "--plant", "poly", *SMALL, "--dataset", str(path))
    assert_clean_failure(result, phrase, store, before)


@pytest.mark.parametrize("command", TRAINERS)
@pytest.mark.parametrize(
    ("content", "phrase"),
    [(b"", "cannot read"), (b"half", "cannot read"), (None, "does not exist")],
)
def test_empty_truncated_or_missing_files(
    command: str, content: bytes | None, phrase: str, store: Path, tmp_path: Path
) -> None:
    path = tmp_path / "data.parquet"
    if content == b"half":
        good = (slot(store, POLY, "dataset") / "data.parquet").read_bytes()
        path.write_bytes(good[: len(good) // 2])
    elif content is not None:
        path.write_bytes(content)
    before = snapshot(store)
    result = hoflon(store, command, "--plant", "poly", *SMALL, "--dataset", str(path))
    assert_clean_failure(result, phrase, store, before)


# ------------------------------------------------------------------------------ bad references


@pytest.mark.parametrize(
    ("args", "phrase"),
    [
        (("train-critic", "--plant", "poly", "--dataset", "v99"), "v99"),
        (("train-aae", "--plant", "poly", "--dataset", "nosuchtag"), "nosuchtag"),
        (("train-iql", "--plant", "poly", "--dataset", f"{PAPER}/dataset/v1"), PAPER),
        (("train-critic", "--plant", "poly", "--dataset", f"{POLY}/aae/v1"), "aae artifact"),
        (("control", "--plant", "poly", "--critic", "v99"), "v99"),
        (("control", "--plant", "poly", "--aae", "nosuchtag"), "nosuchtag"),
        (("control", "--plant", "paper", "--critic", f"{POLY}/critic/v1"), POLY),
        (("control", "--plant", "poly", "--policy", "iql", "--iql", f"{POLY}/aae/v1"), "aae"),
        (("control", "--plant", "poly", "--artifact", "v42"), "v42"),
        (("report", "--plant", "poly", "--rollout", "v9"), "v9"),
        (("report", "--plant", "poly", "--rollout", f"{POLY}/dataset/v1"), "dataset"),
        (("store", "show", f"{POLY}/critic/v5"), "v5"),
        (("store", "tag", f"{POLY}/critic/v1", "latest"), "reserved"),
        (("store", "tag", f"{POLY}/critic/v1", "two words"), "invalid tag name"),
        (("store", "rm", f"{POLY}/dataset/v1"), "--force"),
    ],
)
def test_unknown_or_mismatched_references(args: tuple[str, ...], phrase: str, store: Path) -> None:
    before = snapshot(store)
    assert_clean_failure(hoflon(store, *args), phrase, store, before)


# ------------------------------------------------------------------------------ tampering


def _spy_model_loading(monkeypatch) -> list[str]:
    """Record every model file a library is asked to read."""
    import torch
    import xgboost

    calls: list[str] = []
    torch_load, xgb_load = torch.load, xgboost.Booster.load_model

    def spy_torch(path, *args, **kwargs):
        calls.append(f"torch:{Path(path).name}:weights_only={kwargs.get('weights_only')}")
        return torch_load(path, *args, **kwargs)

    def spy_xgb(self, path):
        calls.append(f"xgboost:{Path(path).name}")
        return xgb_load(self, path)

    monkeypatch.setattr(torch, "load", spy_torch)
    monkeypatch.setattr(xgboost.Booster, "load_model", spy_xgb)
    return calls


@pytest.mark.parametrize(
    ("kind", "name"), [("aae", "model.pt"), ("critic", "model.ubj"), ("critic", "model.json")]
)
def test_nothing_is_loaded_from_a_tampered_artifact(
    kind: str, name: str, store: Path, monkeypatch
) -> None:
    path = writable(slot(store, POLY, kind) / name)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    before = snapshot(store)
    calls = _spy_model_loading(monkeypatch)
    result = hoflon(store, "control", "--plant", "poly", "--episodes", "1", "--steps", "2", *SMALL)
    assert_clean_failure(result, "sha256 mismatch", store, before, {f"{POLY}/{kind}/v1"})
    assert calls == []  # hashes are checked before any model file is opened


def test_a_pickle_in_place_of_torch_weights_is_never_executed(
    store: Path, tmp_path: Path, monkeypatch
) -> None:
    import torch

    marker = tmp_path / "UNPICKLED"

    class Payload:
        def __reduce__(self):
            return (os.mkdir, (str(marker),))

    buffer = io.BytesIO()
    torch.save({"encoder.0.weight": Payload()}, buffer)
    # the manifest is rewritten to match, so only weights_only=True stands in the way
    replace_consistently(slot(store, POLY, "aae"), "model.pt", buffer.getvalue())
    before = snapshot(store)
    calls = _spy_model_loading(monkeypatch)
    result = hoflon(store, "control", "--plant", "poly", "--episodes", "1", "--steps", "2", *SMALL)
    assert_clean_failure(result, "model.pt", store, before)
    assert not marker.exists()
    assert "torch:model.pt:weights_only=True" in calls


@pytest.mark.parametrize(
    ("change", "phrase"),
    [
        (lambda m: m.update(schema_version=2), "newer than the 1 this hoflon supports"),
        (lambda m: m["files"].update({"../../x": m["files"]["model.pt"]}), "outside the artifact"),
        (
            lambda m: m["files"].update({"/etc/passwd": m["files"]["model.pt"]}),
            "outside the artifact",
        ),
    ],
)
def test_newer_or_escaping_manifests_are_refused_by_commands(
    change, phrase: str, store: Path
) -> None:
    path = writable(slot(store, POLY, "aae") / "manifest.json")
    manifest = json.loads(path.read_text())
    change(manifest)
    path.write_text(json.dumps(manifest))
    before = snapshot(store)
    result = hoflon(store, "control", "--plant", "poly", "--aae", "v1", "--episodes", "1", *SMALL)
    assert_clean_failure(result, phrase, store, before, {f"{POLY}/aae/v1"})


def test_a_consistent_artifact_of_the_other_plant_is_refused(store: Path) -> None:
    directory = slot(store, POLY, "critic")
    meta = json.loads((directory / "model.json").read_text())
    meta["plant"] = PAPER
    replace_consistently(directory, "model.json", json.dumps(meta).encode())
    before = snapshot(store)
    result = hoflon(store, "control", "--plant", "poly", "--episodes", "1", "--steps", "2", *SMALL)
    assert_clean_failure(result, f"is for plant '{PAPER}'", store, before)


# ------------------------------------------------------------------------------ usage errors


@pytest.mark.parametrize(
    ("args", "phrase"),
    [
        (("generate-data", "--plant", "poly", "--runs", "many"), "'--runs'"),
        (("train-critic", "--plant", "poly", "--seed", "x"), "'--seed'"),
        (("control", "--plant", "poly", "--episodes", "1.5"), "'--episodes'"),
        (("simulate", "--plant", "poly", "--frobnicate"), "--frobnicate"),
        (("report",), "--plant"),
        (("store", "untag", "x", "--plant", "poly"), "--kind"),
        (("frobnicate",), "frobnicate"),
        (("store", "frobnicate"), "frobnicate"),
        (("store", "gc", "--max-age-minutes", "-1"), "--max-age-minutes"),
    ],
)
def test_usage_errors_are_one_line_and_not_internal_errors(
    args: tuple[str, ...], phrase: str, store: Path
) -> None:
    before = snapshot(store)
    result = hoflon(store, *args)
    assert_clean_failure(result, phrase, store, before)
    assert "internal error" not in result.output


@pytest.mark.parametrize(
    ("argv", "phrase"),
    [
        (["--bogus", "store", "list"], "--bogus"),
        (["frobnicate"], "frobnicate"),
        (["--store"], "--store"),
    ],
)
def test_the_console_script_reports_usage_errors_in_one_line(
    argv: list[str], phrase: str, monkeypatch, capsys
) -> None:
    monkeypatch.setattr(sys, "argv", ["hoflon", *argv])
    with pytest.raises(SystemExit) as info:
        cli_main.main()
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and phrase in err[0], err


def test_bracketed_text_in_a_message_is_shown_literally(store: Path, tmp_path: Path) -> None:
    config = tmp_path / "my.toml"
    config.write_text("[critic]\nbogus = 1\n")
    before = snapshot(store)
    result = hoflon(store, "train-critic", "--plant", "poly", "--config", str(config))
    assert_clean_failure(result, "unknown key 'bogus' in [critic] of my.toml", store, before)


@pytest.mark.parametrize(
    ("option", "value", "phrase"),
    [
        ("--out", "{tmp}/no/such/dir/t.parquet", "does not exist"),
        ("--out", "{tmp}", "is a directory"),
        ("--plot", "{tmp}/t.svg", "unsupported file type '.svg'"),
        ("--plot", "{tmp}/t", "unsupported file type"),
    ],
)
def test_simulate_refuses_unwritable_outputs_before_simulating(
    option: str, value: str, phrase: str, store: Path, tmp_path: Path
) -> None:
    before = snapshot(store)
    target = value.format(tmp=tmp_path)
    result = hoflon(store, "simulate", "--plant", "poly", "--steps", "2", option, target)
    assert_clean_failure(result, phrase, store, before)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["store"]


# ------------------------------------------------------------------------------ failing writes


def _half_then(exc: BaseException):
    """A writer of ``path`` that writes half of what it was given, then raises ``exc``."""

    def write(path: Path, data: bytes) -> None:
        with open(path, "wb") as handle:
            handle.write(data[: max(1, len(data) // 2)])
        raise exc

    return write


def _full_disk() -> OSError:
    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def _patch_parquet(monkeypatch, exc: BaseException) -> None:
    import pyarrow.parquet as pq

    real = pq.write_table

    def write_table(table, where, **kwargs):
        scratch = io.BytesIO()
        real(table, scratch, **kwargs)
        data = scratch.getvalue()
        if hasattr(where, "write"):  # pandas hands over an open file
            where.write(data[: len(data) // 2])
            raise exc
        _half_then(exc)(Path(where), data)

    monkeypatch.setattr(pq, "write_table", write_table)


def _patch_manifest(monkeypatch, exc: BaseException) -> None:
    from hoflon_cli.store import store as store_module

    def write_manifest(directory: Path, manifest: dict) -> Path:
        _half_then(exc)(directory / "manifest.json", json.dumps(manifest).encode())
        return directory / "manifest.json"

    monkeypatch.setattr(store_module, "write_manifest", write_manifest)


def _patch_model_json(monkeypatch, exc: BaseException) -> None:
    from hoflon_cli.learn import critic

    def write_model_json(directory: Path, payload: dict) -> Path:
        _half_then(exc)(directory / "model.json", json.dumps(payload).encode())
        return directory / "model.json"

    monkeypatch.setattr(critic, "write_model_json", write_model_json)


def _patch_torch_save(monkeypatch, exc: BaseException) -> None:
    import torch

    real = torch.save

    def save(obj, where, *args, **kwargs):
        scratch = io.BytesIO()
        real(obj, scratch, *args, **kwargs)
        # torch reports a refused write as a RuntimeError, not an OSError
        _half_then(RuntimeError("[enforce fail at inline_container.cc] unexpected pos"))(
            Path(where), scratch.getvalue()
        )

    monkeypatch.setattr(torch, "save", save)


FULL_DISK_CASES = {
    "dataset payload": (("generate-data", "--plant", "poly", "--runs", "2"), _patch_parquet),
    "dataset manifest": (("generate-data", "--plant", "poly", "--runs", "2"), _patch_manifest),
    "critic model.json": (("train-critic", "--plant", "poly", *SMALL), _patch_model_json),
    "critic manifest": (("train-critic", "--plant", "poly", *SMALL), _patch_manifest),
    "aae weights": (("train-aae", "--plant", "poly", *SMALL), _patch_torch_save),
    "rollout payload": (
        ("control", "--plant", "poly", "--policy", "pi", "--episodes", "1", "--steps", "2"),
        _patch_parquet,
    ),
}


@pytest.mark.parametrize("case", list(FULL_DISK_CASES))
def test_a_disk_full_half_way_leaves_the_store_unchanged(
    case: str, store: Path, monkeypatch
) -> None:
    args, patch = FULL_DISK_CASES[case]
    patch(monkeypatch, _full_disk())
    before = snapshot(store)
    result = hoflon(store, *args)
    phrase = "cannot write" if case == "aae weights" else "no space left on device"
    assert_clean_failure(result, phrase, store, before)


def test_a_disk_full_after_the_commit_does_not_report_failure(store: Path, monkeypatch) -> None:
    from hoflon_cli.store import store as store_module

    real = store_module._write_json_atomic

    def refuse_highwater(path: Path, data) -> None:
        if path.name == ".highwater":
            raise _full_disk()
        real(path, data)

    monkeypatch.setattr(store_module, "_write_json_atomic", refuse_highwater)
    result = hoflon(store, "--json", "generate-data", "--plant", "poly", "--runs", "2")
    assert result.exit_code == 0, result.output
    art = ArtifactStore(store).resolve(json.loads(result.stdout)["artifact"])
    assert art.id == f"{POLY}/dataset/v2"  # complete, verified, and the latest
    assert ArtifactStore(store).latest("dataset", POLY).id == art.id


def test_a_failed_tag_says_the_artifact_was_stored(store: Path, monkeypatch) -> None:
    def refuse(self, *args, **kwargs):
        raise _full_disk()

    monkeypatch.setattr(ArtifactStore, "tag", refuse)
    result = hoflon(store, "generate-data", "--plant", "poly", "--runs", "2", "--tag", "new")
    assert result.exit_code == 2
    [line] = result.stderr.strip().splitlines()
    assert f"stored {POLY}/dataset/v2, but could not tag it 'new'" in line
    assert "No space left on device" in line


def test_simulate_out_keeps_the_old_file_when_the_write_fails(
    store: Path, tmp_path: Path, monkeypatch
) -> None:
    out = tmp_path / "trajectory.parquet"
    out.write_bytes(b"yesterday's results")
    _patch_parquet(monkeypatch, _full_disk())
    result = hoflon(store, "simulate", "--plant", "poly", "--steps", "2", "--out", str(out))
    assert result.exit_code == 2 and "no space left on device" in result.stderr.lower()
    assert out.read_bytes() == b"yesterday's results"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["store", "trajectory.parquet"]


def test_an_interrupt_while_writing_leaves_the_store_unchanged(store: Path, monkeypatch) -> None:
    _patch_parquet(monkeypatch, KeyboardInterrupt())
    before = snapshot(store)
    result = hoflon(store, "generate-data", "--plant", "poly", "--runs", "2")
    assert result.exit_code == 130
    assert result.stderr.strip() == "interrupted"
    assert snapshot(store) == before
    assert list((store / ".tmp").iterdir()) == []


# ------------------------------------------------------------------------------ permissions


def _run_unprivileged(args: list[str], queue) -> None:
    if os.geteuid() == 0:  # root ignores permission bits: drop to 'nobody' in this child
        os.setgroups([])
        os.setgid(65534)
        os.setuid(65534)
    result = runner.invoke(app, args)
    queue.put((result.exit_code, result.stderr, result.output))


@contextlib.contextmanager
def _read_only_copy(toy_store: Path) -> Iterator[tuple[Path, Callable[..., str]]]:
    """A read-only copy of ``toy_store`` and a runner of commands on it as an unprivileged user.

    The runner asserts exit code 2 and returns the single stderr line; on leaving, the copy must
    hold the bytes it started with.
    """
    base = Path(tempfile.mkdtemp(prefix="hoflon-ro-"))
    root = base / "store"
    try:
        os.chmod(base, 0o755)
        shutil.copytree(toy_store, root, symlinks=True)
        before = snapshot(root)
        folders = [root, *(p for p in root.rglob("*") if p.is_dir())]
        for folder in folders:
            os.chmod(folder, 0o555)

        def run(*args: str) -> str:
            ctx = multiprocessing.get_context("fork")
            queue = ctx.Queue()
            command = ["--store", str(root), *args]
            child = ctx.Process(target=_run_unprivileged, args=(command, queue))
            child.start()
            code, stderr, output = queue.get(timeout=120)
            child.join(30)
            assert code == 2, output
            [line] = stderr.strip().splitlines()
            assert "Traceback" not in output
            return line

        yield base, run
        for folder in folders:
            os.chmod(folder, 0o755)
        assert snapshot(root) == before
        assert all(r.ok for r in ArtifactStore(root).verify())
    finally:
        for folder in [root, *root.rglob("*")]:
            if folder.is_dir() and not folder.is_symlink():
                os.chmod(folder, 0o755)
        shutil.rmtree(base)


@pytest.mark.parametrize(
    "args",
    [
        ("generate-data", "--plant", "poly", "--runs", "2"),
        ("control", "--plant", "poly", "--policy", "pi", "--episodes", "1", "--steps", "2"),
        ("store", "tag", f"{POLY}/dataset/v1", "best"),
        ("store", "rm", f"{PAPER}/iql/v1"),  # no children: rm needs no --force
    ],
)
def test_a_store_without_write_permission(args: tuple[str, ...], toy_store: Path) -> None:
    with _read_only_copy(toy_store) as (base, run):
        # the same command on a writable copy first: every module it imports is loaded as root
        scratch = base / "scratch"
        shutil.copytree(toy_store, scratch, symlinks=True)
        assert runner.invoke(app, ["--store", str(scratch), *args]).exit_code == 0
        assert "not writable" in run(*args)


@pytest.mark.parametrize(
    ("args", "work"),
    [
        (("train-critic", "--plant", "poly", *SMALL), "hoflon_cli.learn.critic.train_critic"),
        (("train-aae", "--plant", "poly", *SMALL), "hoflon_cli.learn.aae.train_aae"),
        (("train-iql", "--plant", "poly", *SMALL), "hoflon_cli.learn.iql.train_iql"),
        (
            ("control", "--plant", "poly", "--policy", "pi", "--episodes", "1", "--steps", "2"),
            "hoflon_cli.evaluate.closed_loop.evaluate",
        ),
        (
            ("generate-data", "--plant", "paper", "--runs", "2"),
            "hoflon_cli.data.generate.generate_dataset",
        ),
    ],
)
def test_a_read_only_store_fails_before_the_work(
    args: tuple[str, ...], work: str, toy_store: Path, monkeypatch
) -> None:
    """Minutes of training or episodes are not spent on results that cannot be stored."""

    def refuse(*_args: Any, **_kwargs: Any) -> None:
        raise AssertionError("the work started on a read-only store")

    with _read_only_copy(toy_store) as (_, run):
        monkeypatch.setattr(work, refuse)
        assert "not writable" in run(*args)


# ------------------------------------------------------------------------------ simulator faults


def test_simulator_faults_end_episodes_with_a_status_not_the_evaluation(
    store: Path, monkeypatch
) -> None:
    """Episode 0's integrator fails, episode 1's state turns NaN; episode 2 runs normally."""
    from hoflon_cli.plants.poly import PolyCSTR

    real_initial, real_transition = PolyCSTR.initial_state, PolyCSTR.transition

    def initial_state(self, rngs):
        self.fault_episodes = [int(r.bit_generator.seed_seq.spawn_key[-1]) for r in rngs]
        self.fault_calls = 0
        return real_initial(self, rngs)

    def transition(self, x, actions):
        self.fault_calls += 1
        if self.fault_calls == 2 and 0 in self.fault_episodes:
            raise PlantError("poly bdf integrator failed: step size underflow")
        out = real_transition(self, x, actions)
        if self.fault_calls == 2 and 1 in self.fault_episodes:
            out[self.fault_episodes.index(1)] = np.nan
        return out

    monkeypatch.setattr(PolyCSTR, "initial_state", initial_state)
    monkeypatch.setattr(PolyCSTR, "transition", transition)
    result = hoflon(
        store, "--json", "control", "--plant", "poly", "--policy", "pi", "--episodes", "3",
        "--steps", "4",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["metrics"]["n_not_ok"] == 2 and data["metrics"]["n_episodes"] == 3
    rollout = ArtifactStore(store).resolve(data["artifact"])
    episodes = pd.read_parquet(rollout.file("episodes.parquet")).set_index("run_id")
    assert episodes.loc[0, "status"] == "failed"
    assert "integrator failed" in episodes.loc[0, "message"]
    assert episodes.loc[1, "status"] in ("failed", "non-finite")
    assert "non-finite" in episodes.loc[1, "message"]
    assert episodes.loc[2, "status"] == "ok"
    steps = pd.read_parquet(rollout.file("steps.parquet"))
    assert set(steps.loc[steps["status"] == "ok", "run_id"]) == {2}
    assert rollout.metrics["cumulative_reward"]["mean"] == pytest.approx(
        steps.loc[steps.run_id == 2, "reward"].sum()
    )
