"""``hoflon store ...`` through the real top-level app (typer's CliRunner)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from hoflon_cli.cli.main import app
from hoflon_cli.store import Artifact, ArtifactStore

POLY = "polymerization-cstr"
SUBCOMMANDS = ("list", "show", "verify", "tag", "untag", "rm", "gc")
runner = CliRunner()


def invoke(store_root: Path, *args: str, json_output: bool = False):
    options = ["--store", str(store_root)] + (["--json"] if json_output else [])
    return runner.invoke(app, [*options, "store", *args])


def put(store: ArtifactStore, kind: str = "dataset", plant: str = POLY, **kwargs) -> Artifact:
    with store.create(kind, plant, **kwargs) as writer:
        (writer.path / "data.parquet").write_bytes(b"rows")
    return writer.artifact


def assert_one_line_error(result, *fragments: str) -> None:
    assert result.exit_code != 0
    assert "Traceback" not in result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error:")
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


@pytest.fixture
def store(tmp_path: Path) -> ArtifactStore:
    """An empty store (these tests count exact listings: not conftest's toy-store copy)."""
    return ArtifactStore(tmp_path / "store")


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_every_store_command_has_help_with_an_example(command: str, tmp_path: Path) -> None:
    result = invoke(tmp_path, command, "--help")
    assert result.exit_code == 0, result.output
    assert "Example: hoflon store" in result.output


def test_store_group_help_lists_the_commands(tmp_path: Path) -> None:
    result = invoke(tmp_path, "--help")
    assert result.exit_code == 0
    for command in SUBCOMMANDS:
        assert command in result.output


def test_list_of_an_empty_store_says_how_to_start(store: ArtifactStore) -> None:
    result = invoke(store.root, "list")
    assert result.exit_code == 0
    assert "is empty" in result.stdout
    assert "hoflon generate-data --plant poly --runs 100" in result.stdout
    result = invoke(store.root, "list", json_output=True)
    assert result.exit_code == 0 and json.loads(result.stdout) == []
    assert not store.root.exists()


def test_list_filters_and_shows_latest_and_tags(store: ArtifactStore) -> None:
    data = put(store)
    put(store)
    put(store, kind="critic", parents=[data], metrics={"rmse": 0.5})
    put(store, plant="paper-machine")
    store.tag(data.id, "first")
    result = invoke(store.root, "list", "--plant", "poly", json_output=True)
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    assert [r["id"] for r in rows] == [
        f"{POLY}/dataset/v1",
        f"{POLY}/dataset/v2",
        f"{POLY}/critic/v1",
    ]
    assert [r["tags"] for r in rows] == [["first"], ["latest"], ["latest"]]
    assert rows[2]["parents"] == [data.id] and rows[2]["metrics"] == {"rmse": 0.5}
    result = invoke(store.root, "list", "--kind", "critic", "--plant", POLY, json_output=True)
    assert [r["id"] for r in json.loads(result.stdout)] == [f"{POLY}/critic/v1"]
    table = invoke(store.root, "list")
    assert table.exit_code == 0
    for text in ("paper-machine", POLY, "dataset/v2", "critic/v1", "latest", "first"):
        assert text in table.stdout
    none = invoke(store.root, "list", "--kind", "iql")
    assert none.exit_code == 0 and "no matching artifacts" in none.stdout


def test_show_reports_manifest_lineage_and_verification(store: ArtifactStore) -> None:
    data = put(store, config={"n_runs": 3}, seed=5)
    critic = put(store, kind="critic", parents=[data.id])
    result = invoke(
        store.root, "show", "latest", "--plant", "poly", "--kind", "dataset", json_output=True
    )
    assert result.exit_code == 0, result.output
    shown = json.loads(result.stdout)
    assert shown["id"] == data.id and shown["verified"] is True and shown["problem"] is None
    assert shown["children"] == [critic.id]
    assert shown["manifest"]["config"] == {"n_runs": 3} and shown["manifest"]["seed"] == 5
    text = invoke(store.root, "show", critic.id)
    assert text.exit_code == 0
    assert data.id in text.stdout and "data.parquet" in text.stdout and "ok" in text.stdout
    os.chmod(data.file("data.parquet"), 0o644)
    data.file("data.parquet").write_bytes(b"ROWS")
    tampered = json.loads(invoke(store.root, "show", data.id, json_output=True).stdout)
    assert tampered["verified"] is False and "data.parquet" in tampered["problem"]


def test_verify_passes_then_fails_on_a_tampered_file(store: ArtifactStore) -> None:
    empty = invoke(store.root, "verify")
    assert empty.exit_code == 0 and "nothing to verify" in empty.stdout
    art = put(store)
    put(store, kind="critic")
    ok = invoke(store.root, "verify", json_output=True)
    assert ok.exit_code == 0
    assert json.loads(ok.stdout) == {
        "ok": True,
        "checked": 2,
        "results": [
            {"id": f"{POLY}/dataset/v1", "ok": True, "problem": None},
            {"id": f"{POLY}/critic/v1", "ok": True, "problem": None},
        ],
    }
    (art.path / "stray.txt").write_text("x")
    bad = invoke(store.root, "verify", json_output=True)
    assert bad.exit_code == 1
    report = json.loads(bad.stdout)
    assert report["ok"] is False and "stray.txt" in report["results"][0]["problem"]
    single = invoke(store.root, "verify", "v1", "--plant", "poly", "--kind", "critic")
    assert single.exit_code == 0
    table = invoke(store.root, "verify")
    assert table.exit_code == 1 and "FAILED" in table.stdout and "1 of 2 failed" in table.stderr


def test_tag_untag_and_use_a_tag(store: ArtifactStore) -> None:
    put(store, kind="critic")
    put(store, kind="critic")
    result = invoke(store.root, "tag", "v1", "paper-run", "--plant", "poly", "--kind", "critic")
    assert result.exit_code == 0, result.output
    assert f"tagged {POLY}/critic/v1 as 'paper-run'" in result.stdout
    shown = invoke(store.root, "show", "paper-run", "-p", "poly", "-k", "critic", json_output=True)
    assert json.loads(shown.stdout)["id"] == f"{POLY}/critic/v1"
    assert_one_line_error(
        invoke(store.root, "tag", "v1", "latest", "-p", "poly", "-k", "critic"), "reserved"
    )
    assert_one_line_error(
        invoke(store.root, "tag", "v1", "bad/name", "-p", "poly", "-k", "critic"),
        "invalid tag name",
    )
    removed = invoke(
        store.root, "untag", "paper-run", "-p", "poly", "-k", "critic", json_output=True
    )
    assert removed.exit_code == 0 and json.loads(removed.stdout) == {
        "tag": "paper-run",
        "version": 1,
    }
    assert store.tags("critic", POLY) == {}


def test_rm_refuses_parents_without_force_and_never_reuses_numbers(store: ArtifactStore) -> None:
    data = put(store)
    child = put(store, kind="critic", parents=[data])
    refused = invoke(store.root, "rm", data.id)
    assert_one_line_error(refused, "is a parent of", child.id, "--force")
    assert data.path.exists()
    forced = invoke(store.root, "rm", data.id, "--force", json_output=True)
    assert forced.exit_code == 0, forced.output
    assert json.loads(forced.stdout) == {"id": data.id, "removed_tags": [], "children": [child.id]}
    assert "warning" in forced.stderr
    assert not data.path.exists() and child.path.exists()
    assert put(store).version == 2
    plain = invoke(store.root, "rm", "latest", "--plant", "poly", "--kind", "dataset")
    assert plain.exit_code == 0 and f"removed {POLY}/dataset/v2" in plain.stdout


def test_gc_cleans_leftovers(store: ArtifactStore) -> None:
    put(store)
    leftover = store.root / ".tmp" / "write.999999999.deadbeef.some-other-host"
    leftover.mkdir(parents=True)
    old = 0.0
    os.utime(leftover, (old, old))
    result = invoke(store.root, "gc", json_output=True)
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout) == {
        "removed_temp": [leftover.name],
        "kept_temp": [],
        "removed_tags": [],
    }
    again = invoke(store.root, "gc")
    assert again.exit_code == 0 and "removed 0 abandoned" in again.stdout


def test_errors_are_one_line_without_traceback(store: ArtifactStore, tmp_path: Path) -> None:
    put(store, kind="critic")
    put(store, kind="critic")
    assert_one_line_error(
        invoke(store.root, "show", "v9", "--plant", "poly", "--kind", "critic"),
        "no critic artifact 'v9' for polymerization-cstr (have v1, v2)",
    )
    assert_one_line_error(
        invoke(store.root, "show", "latest", "--kind", "model"), "unknown artifact kind"
    )
    assert_one_line_error(invoke(store.root, "rm", "nope"), "no artifact 'nope'")
    a_file = tmp_path / "not-a-dir"
    a_file.write_text("x")
    assert_one_line_error(invoke(a_file, "list"), "is a file, not a directory")
    manifest = store.root / POLY / "critic" / "v0002" / "manifest.json"
    os.chmod(manifest, 0o644)
    manifest.write_text("{broken")
    assert_one_line_error(invoke(store.root, "show", f"{POLY}/critic/v2"), "corrupt manifest.json")
    assert_one_line_error(
        invoke(store.root, "tag", f"{POLY}/critic/v2", "x"), "corrupt manifest.json"
    )
