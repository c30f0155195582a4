"""Staged artifacts: chunks appear whole, a live session survives gc, a dead one is finalised once."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hoflon_cli.errors import StoreError
from hoflon_cli.store import ArtifactStore, abandoned, stage

PLANT = "test-plant"


def _chunk(text: str):
    return lambda path: path.write_text(text)


def _fill(writer, chunks) -> None:
    (writer.path / "all.txt").write_text("".join(p.read_text() for p in chunks))


def test_chunks_then_one_artifact(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path / "store")
    staged = stage(store, "session", PLANT, config={"a": 1}, seed=0, parents=[])
    for text in ("one\n", "two\n"):
        staged.write_chunk(_chunk(text), ".txt")
    assert [p.name for p in staged.chunks()] == ["000001.txt", "000002.txt"]
    artifact = staged.finalise(_fill, metrics={"rows": 2})
    assert (artifact.path / "all.txt").read_text() == "one\ntwo\n"
    assert artifact.manifest["extra"]["chunks"] == 2 and artifact.metrics == {"rows": 2}
    assert not staged.path.exists() and all(r.ok for r in store.verify())


def test_a_failing_chunk_leaves_no_trace(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path / "store")
    staged = stage(store, "session", PLANT, config={}, seed=None, parents=[])

    def broken(path: Path) -> None:
        path.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError):
        staged.write_chunk(broken)
    staged.write_chunk(_chunk("whole"))
    assert [p.read_text() for p in staged.chunks()] == ["whole"]
    assert [p.name for p in (staged.path / "chunks").iterdir()] == ["000001"]


def test_gc_leaves_a_live_session_alone(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path / "store")
    staged = stage(store, "session", PLANT, config={}, seed=0, parents=[])
    staged.write_chunk(_chunk("x"))
    store.gc(max_age_seconds=0)
    assert staged.path.is_dir() and len(staged.chunks()) == 1
    assert abandoned(store, "session", PLANT) == []  # its writer (this process) holds the lock


_KILLED_WRITER = """
import os, sys
from hoflon_cli.store import ArtifactStore, stage
staged = stage(ArtifactStore(sys.argv[1]), "session", "test-plant", config={}, seed=0, parents=[])
for text in ("a", "b", "c"):
    staged.write_chunk(lambda p, t=text: p.write_text(t))
open(staged.path / "chunks" / ".000004.half.tmp", "w").write("torn")  # killed mid-chunk
os.kill(os.getpid(), 9)
"""


def test_a_killed_writer_is_finalised_once_by_the_next_run(tmp_path: Path) -> None:
    root = tmp_path / "store"
    run = subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(root)], check=False)
    assert run.returncode == -9
    store = ArtifactStore(root)
    assert store.list() == []
    (dead,) = abandoned(store, "session", PLANT)
    artifact = dead.finalise(_fill)
    assert (artifact.path / "all.txt").read_text() == "abc"  # complete up to the last chunk
    assert abandoned(store) == [] and len(store.list(kind="session")) == 1


def test_a_commit_is_never_made_twice(tmp_path: Path) -> None:
    """Killed between the commit and the clean-up: the next run only cleans up."""
    store = ArtifactStore(tmp_path / "store")
    staged = stage(store, "session", PLANT, config={}, seed=0, parents=[])
    staged.write_chunk(_chunk("x"))
    info = json.loads((staged.path / "staged.json").read_text())
    with store.create("session", PLANT, extra={"staged_token": info["token"]}) as writer:
        (writer.path / "all.txt").write_text("x")
    staged.release()
    (dead,) = abandoned(store, "session", PLANT)
    assert dead.finalise(_fill).id == writer.artifact.id
    assert len(store.list(kind="session")) == 1 and not dead.path.exists()


def test_staging_checks_the_store(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path / "store")
    with pytest.raises(StoreError, match="unknown"):
        stage(store, "sessions", PLANT, config={}, seed=0, parents=[])
    if os.geteuid() != 0:  # root may write anywhere
        (tmp_path / "store").mkdir()
        os.chmod(tmp_path / "store", 0o500)
        with pytest.raises(StoreError, match="not writable"):
            stage(store, "session", PLANT, config={}, seed=0, parents=[])
