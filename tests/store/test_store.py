"""The artifact store: versions, aliases, lineage, immutability, verification, concurrency."""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import shutil
import signal
import stat
import tempfile
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest

from hoflon_cli import __version__
from hoflon_cli.errors import ArtifactError, StoreError
from hoflon_cli.store import (
    MANIFEST_SCHEMA_VERSION,
    Artifact,
    ArtifactStore,
    check_plant_id,
    check_tag_name,
)
from hoflon_cli.store import manifest as manifest_module

POLY = "polymerization-cstr"


def put(
    store: ArtifactStore,
    kind: str = "dataset",
    plant: str = POLY,
    files: dict[str, bytes] | None = None,
    **kwargs,
) -> Artifact:
    """Commit one artifact holding ``files`` (default: a small data.parquet)."""
    files = {"data.parquet": b"rows"} if files is None else files
    with store.create(kind, plant, **kwargs) as writer:
        for name, content in files.items():
            target = writer.path / name
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(content)
    return writer.artifact


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` with its bytes (for 'unchanged' assertions)."""
    if not root.exists():
        return {}
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def tamper(path: Path, content: bytes | None) -> None:
    """Overwrite (or delete, for None) a committed read-only file."""
    os.chmod(path, 0o644)
    if content is None:
        path.unlink()
    else:
        path.write_bytes(content)


def rewrite_manifest(art: Artifact, change) -> None:
    path = art.path / "manifest.json"
    manifest = json.loads(path.read_text())
    change(manifest)
    os.chmod(path, 0o644)
    path.write_text(json.dumps(manifest))


@pytest.fixture
def store(tmp_path: Path) -> ArtifactStore:
    """An empty store (these tests count exact versions: not conftest's toy-store copy)."""
    return ArtifactStore(tmp_path / "store")


# ----------------------------------------------------------------------------- put / resolve


def test_versions_count_up_and_every_ref_form_resolves(store: ArtifactStore) -> None:
    arts = [put(store, files={"data.parquet": bytes([i])}) for i in range(3)]
    assert [a.version for a in arts] == [1, 2, 3]
    assert [a.id for a in arts] == [f"{POLY}/dataset/v{i}" for i in (1, 2, 3)]
    assert arts[0].path == store.root / POLY / "dataset" / "v0001"
    assert store.resolve("latest", kind="dataset", plant=POLY).version == 3
    assert store.latest("dataset", POLY).version == 3
    for ref in ("v2", "2", "V2", "v0002", f"{POLY}/dataset/v2", f"{POLY}/dataset/2"):
        assert store.resolve(ref, kind="dataset", plant=POLY).version == 2, ref
    assert store.resolve(f"{POLY}/dataset/v2").version == 2
    assert store.resolve(f"{POLY}/dataset/latest").version == 3
    assert store.resolve("v1", kind="dataset", plant=POLY).id == f"{POLY}/dataset/v1"
    assert store.resolve("v1").file("data.parquet").read_bytes() == b"\x00"


def test_manifest_records_provenance_config_lineage_and_hashes(store: ArtifactStore) -> None:
    @dataclass(frozen=True)
    class Config:
        gamma: float = 0.9
        depth: int = 6
        features: tuple[str, ...] = ("P", "T")

    data = put(store)
    before = datetime.now(timezone.utc)
    with store.create("critic", POLY, config=Config(), seed=7, parents=[data], extra={"x": 1}) as w:
        (w.path / "model.ubj").write_bytes(b"model-bytes")
        (w.path / "scalers" / "deep").mkdir(parents=True)
        (w.path / "scalers" / "deep" / "s.json").write_text("{}")
        w.metrics["rmse"] = np.float64(0.25)
        w.metrics["nan"] = float("nan")
        w.extra["feature_spec"] = np.array([1, 2])
    art = w.artifact
    m = art.manifest
    assert m["schema_version"] == MANIFEST_SCHEMA_VERSION == 1
    assert (m["id"], m["kind"], m["plant"], m["version"]) == (
        f"{POLY}/critic/v1",
        "critic",
        POLY,
        1,
    )
    created = datetime.fromisoformat(m["created_at"].replace("Z", "+00:00"))
    assert created.tzinfo is not None and abs((created - before).total_seconds()) < 60
    assert m["hoflon_version"] == __version__
    assert m["git_commit"] is None or len(m["git_commit"]) == 40
    assert m["config"] == {"gamma": 0.9, "depth": 6, "features": ["P", "T"]}
    assert m["seed"] == 7 and art.seed == 7
    assert m["parents"] == [data.id] == art.parents
    assert m["metrics"] == {"rmse": 0.25, "nan": None}
    assert m["extra"] == {"x": 1, "feature_spec": [1, 2]}
    assert m["files"] == {
        "model.ubj": {"sha256": hashlib.sha256(b"model-bytes").hexdigest(), "size": 11},
        "scalers/deep/s.json": {"sha256": hashlib.sha256(b"{}").hexdigest(), "size": 2},
    }
    on_disk = json.loads((art.path / "manifest.json").read_text())
    assert on_disk == m
    assert art.file("scalers/deep/s.json").read_text() == "{}"
    with pytest.raises(ArtifactError, match="has no file 'nope'"):
        art.file("nope")


def test_git_commit_is_read_from_git_files_without_subprocess(tmp_path: Path) -> None:
    sha = "a" * 40
    git = tmp_path / ".git"
    (git / "refs" / "heads").mkdir(parents=True)
    (git / "HEAD").write_text("ref: refs/heads/main\n")
    (git / "refs" / "heads" / "main").write_text(sha + "\n")
    found = manifest_module._git_dir(tmp_path / "deep" / "er")
    assert found == git
    assert manifest_module._resolve_ref(git, "refs/heads/main") == sha
    (git / "refs" / "heads" / "main").unlink()
    (git / "packed-refs").write_text(f"# pack-refs\n{'b' * 40} refs/heads/main\n")
    assert manifest_module._resolve_ref(git, "refs/heads/main") == "b" * 40
    assert manifest_module._resolve_ref(git, "refs/heads/other") is None


def test_large_files_are_hashed_in_chunks(store: ArtifactStore, monkeypatch) -> None:
    monkeypatch.setattr(manifest_module, "HASH_CHUNK_BYTES", 7)
    content = bytes(range(256)) * 3
    art = put(store, files={"big.bin": content})
    assert art.files["big.bin"]["sha256"] == hashlib.sha256(content).hexdigest()
    assert store.resolve(art.id).size == len(content)


def test_unserializable_config_and_bad_arguments_are_one_line_errors(store: ArtifactStore) -> None:
    with pytest.raises(StoreError, match=r"config\.model\.fn is not JSON-serializable"):
        store.create("critic", POLY, config={"model": {"fn": object()}})
    with pytest.raises(StoreError, match="unknown artifact kind 'model'"):
        store.create("model", POLY)
    with pytest.raises(StoreError, match="invalid plant id"):
        store.create("critic", "Bad Plant!")
    with pytest.raises(StoreError, match="seed must be an integer"):
        store.create("critic", POLY, seed=1.5)
    with pytest.raises(StoreError, match="not an artifact id"):
        store.create("critic", POLY, parents=["data.parquet"])
    with pytest.raises(StoreError, match=f"parent '{POLY}/dataset/v1' is not in store"):
        store.create("critic", POLY, parents=[f"{POLY}/dataset/v1"])
    assert not store.root.exists()  # nothing was written


def test_the_writability_check_creates_nothing(tmp_path: Path) -> None:
    fresh = ArtifactStore(tmp_path / "new" / "store")
    fresh.check_writable("dataset", POLY)  # a new store under a writable folder: fine
    assert not (tmp_path / "new").exists()
    (tmp_path / "file").write_text("x")
    with pytest.raises(StoreError, match="is a file, not a directory"):
        ArtifactStore(tmp_path / "file").check_writable("dataset", POLY)
    with pytest.raises(StoreError, match="unknown artifact kind"):
        fresh.check_writable("model", POLY)


def test_payload_may_not_hold_symlinks_or_a_manifest(store: ArtifactStore, tmp_path: Path) -> None:
    outside = tmp_path / "outside.txt"
    outside.write_text("secret")
    with pytest.raises(StoreError, match="symlink escaping"):
        with store.create("dataset", POLY) as w:
            (w.path / "link").symlink_to(outside)
    with pytest.raises(StoreError, match="manifest.json"):
        with store.create("dataset", POLY) as w:
            (w.path / "manifest.json").write_text("{}")
    assert store.list() == []
    assert list((store.root / ".tmp").iterdir()) == []


def test_plant_ids_and_tag_names() -> None:
    assert check_plant_id(POLY) == POLY
    assert check_plant_id("paper-machine") == "paper-machine"
    assert check_plant_id(" toy-plant\n") == "toy-plant"
    assert check_plant_id("x" * 64) == "x" * 64
    # the store maps no aliases: a short name is just another well-formed id (the caller's
    # business to resolve it first)
    assert check_plant_id("poly") == "poly"
    assert check_plant_id("paper") == "paper"
    for bad in ("Poly Reactor", "", "   ", "-poly", "poly_cstr", "a/b", "x" * 65):
        with pytest.raises(StoreError, match="^invalid plant id .* kebab-case") as info:
            check_plant_id(bad)
        assert "\n" not in str(info.value)
    with pytest.raises(StoreError) as info:
        check_plant_id("Poly Reactor")
    assert str(info.value) == (
        "invalid plant id 'Poly Reactor' (use a kebab-case id like polymerization-cstr)"
    )
    assert check_tag_name("paper-run_1.2") == "paper-run_1.2"
    for bad in ("latest", "LATEST", "v3", "3", "V0012", "-x", "a/b", "", "x" * 65, "tag name"):
        with pytest.raises(StoreError):
            check_tag_name(bad)
    assert check_tag_name("x" * 64) == "x" * 64
    assert check_tag_name("v3a") == "v3a"


def test_the_store_maps_no_plant_aliases(store: ArtifactStore) -> None:
    art = put(store, plant="poly")  # a well-formed id of its own, not polymerization-cstr
    assert art.id == "poly/dataset/v1"
    assert art.path == store.root / "poly" / "dataset" / "v0001"
    assert store.latest("dataset", POLY) is None
    assert store.resolve("latest", kind="dataset", plant="poly").id == art.id


# ----------------------------------------------------------------------------- tags


def test_tags_resolve_move_and_are_scoped_per_plant_and_kind(store: ArtifactStore) -> None:
    put(store)
    put(store)
    put(store, kind="critic")
    put(store, plant="paper-machine")
    assert store.tag("v1", "best", kind="dataset", plant=POLY).version == 1
    assert store.resolve("best", kind="dataset", plant=POLY).version == 1
    assert store.resolve("best").id == f"{POLY}/dataset/v1"  # unique across the store
    store.tag(f"{POLY}/dataset/v2", "best")  # moves the tag
    assert store.resolve("best", kind="dataset", plant=POLY).version == 2
    assert store.tags("dataset", POLY) == {"best": 2}
    with pytest.raises(StoreError, match="no critic artifact 'best'"):
        store.resolve("best", kind="critic", plant=POLY)
    store.tag("latest", "best", kind="dataset", plant="paper-machine")
    with pytest.raises(StoreError, match="ambiguous"):
        store.resolve("best")
    assert store.tags_of(store.resolve("v2", "dataset", POLY)) == ["best"]
    with pytest.raises(StoreError, match="reserved"):
        store.tag("v1", "latest", kind="dataset", plant=POLY)
    assert store.untag("best", "dataset", POLY) == 2
    assert store.tags("dataset", POLY) == {}
    with pytest.raises(StoreError, match="no tag 'best'"):
        store.untag("best", "dataset", POLY)
    # the tag file is replaced atomically: no temporary files remain beside it
    assert sorted(p.name for p in (store.root / POLY / "dataset").iterdir()) == [
        ".highwater",
        ".lock",
        "tags.json",
        "v0001",
        "v0002",
    ]


# ----------------------------------------------------------------------------- lineage, rm


def test_lineage_protects_parents_and_rm_keeps_others_intact(store: ArtifactStore) -> None:
    data = put(store)
    critic = put(store, kind="critic", parents=[data.id])
    aae = put(store, kind="aae", parents=[data])
    assert store.children(data) == [critic.id, aae.id]
    with pytest.raises(StoreError, match=f"{data.id} is a parent of .*--force"):
        store.rm(data.id)
    store.tag(data.id, "keep")
    result = store.rm(data.id, force=True)
    assert result.id == data.id
    assert result.removed_tags == ["keep"]
    assert result.children == [critic.id, aae.id]
    assert not data.path.exists()
    # the children still resolve and verify; their lineage names the removed id
    assert store.resolve(critic.id).parents == [data.id]
    assert all(r.ok for r in store.verify())
    assert store.tags("dataset", POLY) == {}


def test_version_numbers_are_never_reused_after_rm(store: ArtifactStore) -> None:
    put(store)
    put(store)
    store.rm("v2", kind="dataset", plant=POLY)
    assert store.latest("dataset", POLY).version == 1
    assert put(store).version == 3
    store.rm("latest", kind="dataset", plant=POLY)
    store.rm("v1", kind="dataset", plant=POLY)
    assert store.latest("dataset", POLY) is None
    assert store.list() == []
    assert put(store).version == 4
    with pytest.raises(
        StoreError, match=r"no dataset artifact 'v2' for polymerization-cstr \(have v4\)"
    ):
        store.rm("v2", kind="dataset", plant=POLY)


# ----------------------------------------------------------------------------- immutability


def test_committed_artifacts_are_read_only_and_slots_cannot_be_rewritten(
    store: ArtifactStore,
) -> None:
    art = put(store, files={"data.parquet": b"abc", "sub/x.bin": b"x"})
    for name in ("manifest.json", "data.parquet", "sub/x.bin"):
        mode = stat.S_IMODE((art.path / name).stat().st_mode)
        assert mode & 0o222 == 0, f"{name} is writable ({oct(mode)})"
    # claiming an occupied slot by rename fails: a committed version can never be replaced
    impostor = store.root / "impostor"
    impostor.mkdir()
    (impostor / "manifest.json").write_text("{}")
    with pytest.raises(OSError):
        os.rename(impostor, art.path)
    assert store.resolve(art.id).file("data.parquet").read_bytes() == b"abc"
    # a writer is single-use
    writer = store.create("dataset", POLY)
    with writer:
        pass
    with pytest.raises(StoreError, match="only once"):
        with writer:
            pass
    assert put(store).version == 3


def test_exception_inside_the_block_leaves_the_store_unchanged(store: ArtifactStore) -> None:
    put(store)
    store.tag("v1", "best", kind="dataset", plant=POLY)
    before = snapshot(store.root)
    writer = store.create("dataset", POLY)
    with pytest.raises(ValueError, match="boom"):
        with writer:
            (writer.path / "data.parquet").write_bytes(b"half")
            raise ValueError("boom")
    assert not writer.path.exists()
    assert snapshot(store.root) == before
    assert store.latest("dataset", POLY).version == 1
    with pytest.raises(StoreError, match="not committed"):
        _ = writer.artifact
    assert put(store).version == 2  # the failed write did not burn a number


# ----------------------------------------------------------------------------- verification


@pytest.mark.parametrize(
    ("action", "message"),
    [
        ("modify", r"file 'data\.parquet' of .* was modified \(sha256 mismatch\)"),
        ("resize", r"file 'data\.parquet' of .* has 5 bytes, manifest says 4"),
        ("delete", r"file 'sub/model\.ubj' of .* is missing"),
        ("add", r"unexpected file 'sub/new\.txt' in .* \(not in its manifest\)"),
    ],
)
def test_resolve_verifies_every_file(store: ArtifactStore, action: str, message: str) -> None:
    art = put(store, files={"data.parquet": b"rows", "sub/model.ubj": b"m"})
    if action == "modify":
        tamper(art.path / "data.parquet", b"ROWS")
    elif action == "resize":
        tamper(art.path / "data.parquet", b"rows!")
    elif action == "delete":
        tamper(art.path / "sub" / "model.ubj", None)
    else:
        (art.path / "sub" / "new.txt").write_text("surprise")
    with pytest.raises(ArtifactError, match=message) as info:
        store.resolve("latest", kind="dataset", plant=POLY)
    assert "\n" not in str(info.value)
    with pytest.raises(ArtifactError):
        store.latest("dataset", POLY)
    [result] = store.verify()
    assert not result.ok and result.id == art.id
    assert store.resolve(art.id, verify=False).id == art.id  # listing-style reads still work


@pytest.mark.parametrize(
    "bad_path", ["../outside.txt", "/etc/passwd", "a/../../x", "sub\\..\\x", "./data.parquet"]
)
def test_manifest_paths_outside_the_artifact_are_refused(
    store: ArtifactStore, bad_path: str
) -> None:
    art = put(store)
    entry = art.files["data.parquet"]
    rewrite_manifest(art, lambda m: m["files"].update({bad_path: entry}))
    with pytest.raises(ArtifactError, match="outside the artifact directory"):
        store.resolve(art.id)


def test_symlink_escaping_the_artifact_is_refused(store: ArtifactStore, tmp_path: Path) -> None:
    art = put(store, files={"data.parquet": b"rows"})
    outside = tmp_path / "outside.parquet"
    outside.write_bytes(b"rows")  # same bytes: only the link itself can give it away
    tamper(art.path / "data.parquet", None)
    (art.path / "data.parquet").symlink_to(outside)
    with pytest.raises(ArtifactError, match="'data.parquet' .* is a symlink escaping"):
        store.resolve(art.id)


def test_newer_schema_and_corrupt_manifests_are_refused(store: ArtifactStore) -> None:
    newer, corrupt, moved = put(store), put(store), put(store)
    rewrite_manifest(newer, lambda m: m.update(schema_version=MANIFEST_SCHEMA_VERSION + 1))
    with pytest.raises(
        ArtifactError, match=r"schema_version 2, newer than the 1 this hoflon supports"
    ):
        store.resolve(newer.id)
    os.chmod(corrupt.path / "manifest.json", 0o644)
    (corrupt.path / "manifest.json").write_text('{"schema_version": 1, "id": ')
    with pytest.raises(ArtifactError, match="corrupt manifest.json"):
        store.resolve(corrupt.id)
    rewrite_manifest(moved, lambda m: m.update(id=f"{POLY}/dataset/v1", version=1))
    with pytest.raises(ArtifactError, match="describes"):
        store.resolve(moved.id)
    # listing skips unreadable manifests; verify reports all three
    assert store.list() == []
    problems = {r.id: r.problem for r in store.verify() if not r.ok}
    assert set(problems) == {newer.id, corrupt.id, moved.id}


def test_unknown_refs_list_what_exists(store: ArtifactStore) -> None:
    put(store, kind="critic")
    put(store, kind="critic")
    with pytest.raises(StoreError) as info:
        store.resolve("v9", kind="critic", plant=POLY)
    assert str(info.value) == "no critic artifact 'v9' for polymerization-cstr (have v1, v2)"
    store.tag("v1", "best", kind="critic", plant=POLY)
    with pytest.raises(StoreError, match=r"\(have v1, v2; tags: best\)"):
        store.resolve("nope", kind="critic", plant=POLY)
    with pytest.raises(
        StoreError, match=r"no aae artifact 'latest' for polymerization-cstr \(have none yet\)"
    ):
        store.resolve("latest", kind="aae", plant=POLY)
    with pytest.raises(
        StoreError, match=r"no artifact 'v7' in store .* \(have polymerization-cstr/critic/v1"
    ):
        store.resolve("v7")
    with pytest.raises(StoreError, match="is a critic artifact, not a dataset"):
        store.resolve(f"{POLY}/critic/v1", kind="dataset")
    with pytest.raises(StoreError, match="malformed artifact reference"):
        store.resolve("a/b")
    assert store.latest("aae", POLY) is None


def test_store_paths_that_cannot_be_used(tmp_path: Path) -> None:
    a_file = tmp_path / "file"
    a_file.write_text("x")
    with pytest.raises(StoreError, match="is a file, not a directory"):
        ArtifactStore(a_file)
    with pytest.raises(StoreError, match="no artifact store at"):
        ArtifactStore(tmp_path / "missing", create=False)


def test_an_empty_or_missing_store_reads_as_empty(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path / "never-created")
    assert store.list() == [] and store.is_empty()
    assert store.latest("critic", POLY) is None
    assert store.verify() == []
    result = store.gc()
    assert (result.removed_temp, result.removed_tags) == ([], [])
    assert not store.root.exists()  # reads never create the directory


def _write_as_unprivileged(root: str, queue) -> None:
    if os.geteuid() == 0:  # root ignores permission bits: drop to 'nobody' in this child
        os.setgid(65534)
        os.setuid(65534)
    try:
        store = ArtifactStore(root)
        with store.create("dataset", POLY) as writer:
            (writer.path / "data.parquet").write_bytes(b"x")
    except StoreError as err:
        queue.put(("StoreError", str(err)))
    except BaseException as err:  # noqa: BLE001 - report anything else to the parent
        queue.put((type(err).__name__, str(err)))
    else:
        queue.put(("ok", ""))


def test_writing_to_a_read_only_store_is_a_store_error() -> None:
    base = Path(tempfile.mkdtemp(prefix="hoflon-ro-"))
    try:
        os.chmod(base, 0o755)
        root = base / "store"
        root.mkdir()
        os.chmod(root, 0o555)
        ctx = multiprocessing.get_context("fork")
        queue = ctx.Queue()
        child = ctx.Process(target=_write_as_unprivileged, args=(str(root), queue))
        child.start()
        child.join(30)
        kind, message = queue.get(timeout=5)
        assert kind == "StoreError", message
        assert "not writable" in message and "\n" not in message
        assert list(root.iterdir()) == []
    finally:
        os.chmod(base / "store", 0o755)
        shutil.rmtree(base)


# ----------------------------------------------------------------------------- concurrency, crashes


def _write_many(root: str, worker: int, n_writes: int) -> None:
    store = ArtifactStore(root)
    for i in range(n_writes):
        with store.create("critic", POLY, config={"worker": worker, "i": i}) as writer:
            (writer.path / "model.ubj").write_bytes(f"{worker}-{i}".encode() * 100)


def test_concurrent_writers_get_distinct_versions(store: ArtifactStore) -> None:
    ctx = multiprocessing.get_context("fork")
    workers = [ctx.Process(target=_write_many, args=(str(store.root), w, 5)) for w in range(4)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join(60)
        assert worker.exitcode == 0
    arts = store.list(kind="critic")
    assert [a.version for a in arts] == list(range(1, 21))
    written = {(a.config["worker"], a.config["i"]) for a in arts}
    assert written == {(w, i) for w in range(4) for i in range(5)}
    assert store.latest("critic", POLY).version == 20
    assert all(r.ok for r in store.verify()) and len(store.verify()) == 20
    assert list((store.root / ".tmp").iterdir()) == []


def _write_then_hang(root: str, ready) -> None:
    store = ArtifactStore(root)
    with store.create("dataset", POLY) as writer:
        (writer.path / "data.parquet").write_bytes(b"half a file")
        ready.set()
        time.sleep(60)


def test_a_writer_killed_mid_write_leaves_the_store_verifiable(store: ArtifactStore) -> None:
    first = put(store)
    ctx = multiprocessing.get_context("fork")
    ready = ctx.Event()
    child = ctx.Process(target=_write_then_hang, args=(str(store.root), ready))
    child.start()
    assert ready.wait(30)
    # while it is alive, gc leaves its temporary directory alone
    assert len(store.gc().kept_temp) == 1
    os.kill(child.pid, signal.SIGKILL)
    child.join(30)
    assert child.exitcode == -signal.SIGKILL
    assert [a.id for a in store.list()] == [first.id]
    assert store.latest("dataset", POLY).id == first.id
    assert all(r.ok for r in store.verify())
    leftovers = list((store.root / ".tmp").iterdir())
    assert len(leftovers) == 1 and leftovers[0].name.startswith(f"write.{child.pid}.")
    result = store.gc()
    assert result.removed_temp == [leftovers[0].name] and result.kept_temp == []
    assert list((store.root / ".tmp").iterdir()) == []
    assert put(store).version == 2


def test_gc_removes_old_temp_dirs_and_dangling_tags(store: ArtifactStore) -> None:
    put(store)
    put(store)
    store.tag("v2", "best", kind="dataset", plant=POLY)
    store.tag("v1", "old", kind="dataset", plant=POLY)
    # someone deletes a version by hand: the tag now dangles
    slot = store.root / POLY / "dataset" / "v0002"
    os.chmod(slot / "data.parquet", 0o644)
    shutil.rmtree(slot)
    with pytest.raises(StoreError, match="points at v2, which no longer exists"):
        store.resolve("best", kind="dataset", plant=POLY)
    assert [r.id for r in store.verify() if not r.ok] == [f"{POLY}/dataset:best"]
    # an open writer of this (live) process is kept unless it is older than max_age_seconds
    with store.create("dataset", POLY) as writer:
        first = store.gc()
        assert first.kept_temp == [writer.path.name] and first.removed_temp == []
        assert first.removed_tags == [f"{POLY}/dataset:best"]
        old = time.time() - 3600
        os.utime(writer.path, (old, old))
        result = store.gc(max_age_seconds=60)
        assert result.removed_temp == [writer.path.name]
        assert result.removed_tags == []
        writer.path.mkdir()  # let the block finish normally
    assert store.tags("dataset", POLY) == {"old": 1}
    assert all(r.ok for r in store.verify())
    # a tags file half-written by a process that died (pid 999999999 is never alive)
    half = store.root / POLY / "dataset" / ".tags.json.999999999.0badc0de.tmp"
    half.write_text('{"be')
    assert store.gc().removed_temp == [f"{POLY}/dataset/{half.name}"]
    assert not half.exists() and store.tags("dataset", POLY) == {"old": 1}
