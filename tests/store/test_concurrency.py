"""Several processes on one store at once, and processes killed while they write.

Everything here runs real ``hoflon`` processes (``python -m hoflon_cli.cli.main``):

- trainers and a generator writing to one store at the same time all succeed, with distinct
  versions; a reader polling ``latest`` meanwhile only ever sees complete, verified artifacts
  and never sees the version go down;
- processes tagging at the same time keep every tag (the lock serialises ``tags.json``);
- a process killed with SIGKILL at each point of a write (payload half-written, payload being
  hashed, manifest written but not yet renamed, renamed but high-water mark not yet written, a
  tags file half-written) leaves the store listing as it was, or holding exactly the new
  complete artifact when the rename had already happened; ``latest`` is complete, ``verify``
  passes, ``gc`` removes the leftovers and the next write takes a fresh version number.

Each test works on a private copy of the session's toy store (the conftest ``store`` fixture:
poly dataset v1 tagged 'baseline', critic, AAE and IQL v1; paper's dataset and models).

These are the tests to repeat: ``for i in $(seq 20); do pytest tests/store/test_concurrency.py
-q || break; done``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hoflon_cli.store import ArtifactStore

POLY = "polymerization-cstr"
CLI = [sys.executable, "-m", "hoflon_cli.cli.main"]
TIMEOUT = 180


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("HOFLON_STORE", None)
    env["PYTHONWARNINGS"] = "ignore::DeprecationWarning"
    return env


def _start(store: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*CLI, "--store", str(store), "--json", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
    )


def test_concurrent_trainers_and_a_generator_all_commit_and_latest_stays_complete(
    store: Path,
) -> None:
    processes = [
        _start(store, "train-critic", "--plant", "poly", "--profile", "small", "--seed", str(i))
        for i in range(2)
    ]
    processes.append(
        _start(store, "generate-data", "--plant", "poly", "--runs", "3", "--seed", "7")
    )
    reader = ArtifactStore(store)
    seen = {"dataset": 1, "critic": 1}
    polls = 0
    deadline = time.monotonic() + TIMEOUT
    while any(p.poll() is None for p in processes) and time.monotonic() < deadline:
        for kind in seen:
            latest = reader.latest(kind, POLY)  # verifies every file: never a partial artifact
            version = latest.version if latest is not None else 0
            assert version >= seen[kind], f"latest {kind} went from v{seen[kind]} to v{version}"
            seen[kind] = version
        polls += 1
    results = [p.communicate(timeout=TIMEOUT) for p in processes]
    for process, (_out, err) in zip(processes, results, strict=True):
        assert process.returncode == 0, err
    ids = [json.loads(out)["artifact"] for out, _ in results]
    assert sorted(ids[:2]) == [f"{POLY}/critic/v2", f"{POLY}/critic/v3"]
    assert ids[2] == f"{POLY}/dataset/v2"
    assert polls > 0
    final = ArtifactStore(store)
    assert [r for r in final.verify() if not r.ok] == []
    assert final.latest("critic", POLY).version == 3
    for critic in final.list(kind="critic", plant=POLY):
        # each trainer read 'latest' while dataset v2 was being written: it got v1 or v2, both
        # complete (critic v1 is the toy store's own, trained on v1)
        assert critic.parents in ([f"{POLY}/dataset/v1"], [f"{POLY}/dataset/v2"])
    assert list((store / ".tmp").iterdir()) == []


def test_concurrent_tagging_keeps_every_tag(store: Path) -> None:
    names = [f"run-{i}" for i in range(4)]
    processes = [_start(store, "store", "tag", f"{POLY}/dataset/v1", name) for name in names]
    for process in processes:
        _, err = process.communicate(timeout=TIMEOUT)
        assert process.returncode == 0, err
    tags = ArtifactStore(store).tags("dataset", POLY)
    assert tags == {"baseline": 1, **{name: 1 for name in names}}


# ------------------------------------------------------------------------------ SIGKILL


HOOK = r"""
import io, os, sys, time
from pathlib import Path

ready, point, args = Path(sys.argv[1]), sys.argv[2], sys.argv[3:]


def hang():
    ready.write_text(str(os.getpid()))
    time.sleep(600)


from hoflon_cli.store import store as store_module

if point == "payload":
    import pyarrow.parquet as pq

    real_write = pq.write_table

    def write_table(table, where, **kwargs):
        buffer = io.BytesIO()
        real_write(table, buffer, **kwargs)
        data = buffer.getvalue()
        with open(where, "wb") as handle:
            handle.write(data[: len(data) // 2])
        hang()

    pq.write_table = write_table
elif point == "hashing":
    real_hash = store_module.hash_file

    def hash_file(path, **kwargs):
        real_hash(path, **kwargs)
        hang()

    store_module.hash_file = hash_file
elif point == "renaming":
    real_rename = os.rename

    def rename(source, target, *rest, **kwargs):
        if Path(target).name.startswith("v0"):
            hang()
        return real_rename(source, target, *rest, **kwargs)

    os.rename = rename
elif point == "highwater":
    real_json = store_module._write_json_atomic

    def write_json(path, data):
        if path.name == ".highwater":
            hang()
        return real_json(path, data)

    store_module._write_json_atomic = write_json
elif point == "tags":
    real_replace = os.replace

    def replace(source, target, *rest, **kwargs):
        if Path(target).name == "tags.json":
            hang()
        return real_replace(source, target, *rest, **kwargs)

    os.replace = replace
sys.argv = ["hoflon", *args]
from hoflon_cli.cli.main import main

main()
"""

GENERATE = ("generate-data", "--plant", "poly", "--runs", "2", "--seed", "5")
KILL_POINTS = {
    "payload": GENERATE,
    "hashing": GENERATE,
    "renaming": GENERATE,
    "highwater": GENERATE,
    "tags": ("store", "tag", f"{POLY}/dataset/v1", "best"),
}


def _listing(store: Path) -> list[str]:
    return sorted(a.id for a in ArtifactStore(store).list())


@pytest.mark.parametrize("point", list(KILL_POINTS))
def test_a_process_killed_while_writing_leaves_a_consistent_store(
    point: str, store: Path, tmp_path: Path, cli
) -> None:
    ready = tmp_path / "ready"
    before = _listing(store)
    old_latest = ArtifactStore(store).latest("dataset", POLY).id
    assert old_latest == f"{POLY}/dataset/v1"
    tags_before = ArtifactStore(store).tags("dataset", POLY)
    child = subprocess.Popen(
        [sys.executable, "-c", HOOK, str(ready), point, "--store", str(store), *KILL_POINTS[point]],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
    )
    deadline = time.monotonic() + TIMEOUT
    while not ready.exists() and child.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert ready.exists(), child.stderr.read() if child.poll() is not None else "no write started"
    committed = point == "highwater"  # killed after the rename: the artifact is complete
    new = [f"{POLY}/dataset/v2"] if committed else []
    # while the writer hangs, readers see the store as it was (or with the renamed artifact)
    assert ArtifactStore(store).latest("dataset", POLY).id == (new or [old_latest])[-1]
    os.kill(child.pid, signal.SIGKILL)
    child.wait(timeout=TIMEOUT)
    child.stderr.close()
    assert child.returncode == -signal.SIGKILL

    after = ArtifactStore(store)
    assert _listing(store) == sorted(before + new)
    assert after.latest("dataset", POLY).id == (new or [old_latest])[-1]
    assert all(r.ok for r in after.verify())
    assert after.tags("dataset", POLY) == tags_before
    cleaned = after.gc()
    assert cleaned.kept_temp == []
    assert list((store / ".tmp").iterdir()) == []
    assert not any(p.name.endswith(".tmp") for p in (store / POLY / "dataset").iterdir())
    # the next write takes a fresh number, never one that a dead writer may have claimed
    result = cli(store, *GENERATE, json=True)
    assert cli.json_out(result)["artifact"] == f"{POLY}/dataset/v{3 if committed else 2}"
    assert all(r.ok for r in ArtifactStore(store).verify())
