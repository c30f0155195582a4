"""``hoflon store``: list, show, verify, tag, untag, rm and gc artifacts of the store."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import typer
from rich.table import Table

from hoflon_cli.cli.common import HoflonGroup, console, emit, err_console, open_store

__all__ = ["app"]

app = typer.Typer(
    cls=HoflonGroup,
    no_args_is_help=True,
    help=(
        "Inspect and manage the artifact store.\n\n"
        "Artifacts live under <store>/<plant>/<kind>/vNNNN/ with a manifest.json holding their "
        "config, seed, lineage, metrics and the SHA-256 of every file. A REF is a full id "
        "(polymerization-cstr/critic/v3) or, with --plant/--kind, 'latest', 'v3' or a tag."
    ),
    epilog="Example: hoflon store list --plant poly",
)

PLANT_OPTION = typer.Option(
    None, "--plant", "-p", help="Plant: poly, paper, or a long id (polymerization-cstr)."
)
KIND_OPTION = typer.Option(
    None, "--kind", "-k", help="Artifact kind: dataset, critic, aae, iql, rollout or report."
)
_START_HINT = "start with: hoflon generate-data --plant poly --runs 100"


def _size(n_bytes: int) -> str:
    value = float(n_bytes)
    for unit in ("B", "KB", "MB", "GB"):
        if value < 1024 or unit == "GB":
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1024
    return f"{value:.1f} GB"  # pragma: no cover - loop always returns


def _when(created_at: str) -> str:
    return created_at.replace("T", " ")[:16]


def _relative(parent: str, plant: str) -> str:
    """A parent id without the plant prefix when it is the same plant (keeps tables narrow)."""
    prefix = f"{plant}/"
    return parent[len(prefix) :] if parent.startswith(prefix) else parent


def _metric_text(metrics: dict[str, Any], limit: int = 3) -> str:
    parts = []
    for key, value in list(metrics.items())[:limit]:
        if isinstance(value, float):
            parts.append(f"{key}={value:.4g}")
        elif isinstance(value, int | str | bool) or value is None:
            parts.append(f"{key}={value}")
    more = len(metrics) - limit
    return "  ".join(parts) + (f"  (+{more})" if more > 0 else "")


@app.command("list")
def list_artifacts(
    ctx: typer.Context,
    plant: str | None = PLANT_OPTION,
    kind: str | None = KIND_OPTION,
) -> None:
    """List the artifacts of the store, with tags, lineage and headline metrics.

    Example: hoflon store list --plant poly --kind critic
    """
    from hoflon_cli.jobs.inventory import listing

    store = open_store(ctx)
    rows = listing(store, plant, kind)
    emit(ctx, rows, lambda: _render_listing(store, rows))


def _render_listing(store: Any, rows: list[dict[str, Any]]) -> None:
    if not rows:
        if store.is_empty():
            console.print(f"store {store.display_root} is empty — {_START_HINT}")
        else:
            console.print(
                f"no matching artifacts in store {store.display_root} (try without --plant/--kind)"
            )
        return
    # one table per plant, so the artifact column can drop the (long) plant id
    for plant_id in dict.fromkeys(row["plant"] for row in rows):
        table = Table(title=f"{plant_id}  ({store.display_root})", title_justify="left")
        table.add_column("artifact", no_wrap=True)
        table.add_column("created (UTC)", no_wrap=True)
        table.add_column("size", justify="right", no_wrap=True)
        for column in ("tags", "parents", "metrics"):
            table.add_column(column)
        for row in (r for r in rows if r["plant"] == plant_id):
            table.add_row(
                _relative(row["id"], plant_id),
                _when(row["created_at"]),
                _size(row["size"]),
                ", ".join(row["tags"]),
                ", ".join(_relative(parent, plant_id) for parent in row["parents"]),
                _metric_text(row["metrics"]),
            )
        console.print(table)


@app.command("show")
def show(
    ctx: typer.Context,
    ref: str = typer.Argument(
        ..., help="Artifact: full id, or latest / vN / tag with --plant and --kind."
    ),
    plant: str | None = PLANT_OPTION,
    kind: str | None = KIND_OPTION,
) -> None:
    """Show one artifact: provenance, lineage, metrics, files and whether its hashes check out.

    Example: hoflon store show latest --plant poly --kind critic
    """
    from hoflon_cli.jobs.inventory import describe

    data = describe(open_store(ctx), ref, plant, kind)
    art = data.pop("artifact")
    emit(ctx, data, lambda: _render_show(art, data))


def _render_show(art: Any, data: dict[str, Any]) -> None:
    manifest = art.manifest
    info = Table.grid(padding=(0, 2))
    info.add_column(style="bold")
    info.add_column()
    status = "[green]ok[/]" if data["verified"] else f"[red]FAILED[/] {data['problem']}"
    for label, value in (
        ("id", art.id),
        ("path", str(art.path)),
        ("created (UTC)", _when(art.created_at)),
        ("hoflon", str(manifest.get("hoflon_version"))),
        ("git commit", str(manifest.get("git_commit") or "unknown")),
        ("seed", str(art.seed)),
        ("parents", ", ".join(art.parents) or "-"),
        ("children", ", ".join(data["children"]) or "-"),
        ("tags", ", ".join(data["tags"]) or "-"),
        ("hashes", status),
    ):
        info.add_row(label, value)
    console.print(info)
    _render_contents(art)


def _render_contents(art: Any) -> None:
    if art.metrics:
        metrics = Table("metric", "value", title="metrics", title_justify="left")
        for key, value in art.metrics.items():
            metrics.add_row(key, json.dumps(value) if not isinstance(value, str) else value)
        console.print(metrics)
    files = Table("file", "size", "sha256", title="files", title_justify="left")
    for name, entry in art.files.items():
        files.add_row(name, _size(entry["size"]), entry["sha256"][:16] + "…")
    console.print(files)
    if art.config:
        console.print("[bold]config[/]")
        console.print(json.dumps(art.config, indent=2), markup=False)


@app.command("verify")
def verify(
    ctx: typer.Context,
    ref: str | None = typer.Argument(None, help="Artifact to check; every artifact when omitted."),
    plant: str | None = PLANT_OPTION,
    kind: str | None = KIND_OPTION,
) -> None:
    """Re-hash artifacts and compare with their manifests; exits 1 if anything is wrong.

    Example: hoflon store verify            (everything)
    """
    from hoflon_cli.jobs.inventory import scope

    store = open_store(ctx)
    plant, ref = scope(plant, ref)
    results = store.verify(ref, kind=kind, plant=plant)
    ok = all(r.ok for r in results)
    data = {"ok": ok, "checked": len(results), "results": [dataclasses.asdict(r) for r in results]}

    def render() -> None:
        if not results:
            console.print(f"nothing to verify: store {store.display_root} has no artifacts")
            return
        table = Table("artifact", "status", "problem")
        for r in results:
            table.add_row(r.id, "[green]ok[/]" if r.ok else "[red]FAILED[/]", r.problem or "")
        console.print(table)
        bad = sum(not r.ok for r in results)
        if bad:
            err_console.print(f"[bold red]{bad} of {len(results)} failed verification[/]")

    emit(ctx, data, render)
    if not ok:
        raise typer.Exit(1)


@app.command("tag")
def tag(
    ctx: typer.Context,
    ref: str = typer.Argument(
        ..., help="Artifact to tag (full id, or latest / vN with --plant/--kind)."
    ),
    name: str = typer.Argument(
        ..., help="Tag name: letters, digits, '.', '_', '-' (not 'latest', not vN)."
    ),
    plant: str | None = PLANT_OPTION,
    kind: str | None = KIND_OPTION,
) -> None:
    """Give an artifact a name (moves the tag if it already exists for that plant and kind).

    Example: hoflon store tag latest paper-run --plant poly --kind critic
    """
    from hoflon_cli.jobs.inventory import scope

    plant, ref = scope(plant, ref)
    art = open_store(ctx).tag(str(ref), name, kind=kind, plant=plant)
    emit(
        ctx,
        {"id": art.id, "tag": name},
        lambda: console.print(f"tagged {art.id} as '{name}'"),
    )


@app.command("untag")
def untag(
    ctx: typer.Context,
    name: str = typer.Argument(..., help="Tag to remove."),
    plant: str = typer.Option(..., "--plant", "-p", help="Plant: poly, paper, or a long id."),
    kind: str = typer.Option(..., "--kind", "-k", help="Artifact kind of the tag."),
) -> None:
    """Remove a tag (the artifact itself stays).

    Example: hoflon store untag paper-run --plant poly --kind critic
    """
    from hoflon_cli.jobs.inventory import scope

    version = open_store(ctx).untag(name, kind=kind, plant=str(scope(plant)[0]))
    emit(
        ctx,
        {"tag": name, "version": version},
        lambda: console.print(f"removed tag '{name}' (it pointed at v{version})"),
    )


@app.command("rm")
def rm(
    ctx: typer.Context,
    ref: str = typer.Argument(
        ..., help="Artifact to remove (full id, or vN / tag with --plant/--kind)."
    ),
    plant: str | None = PLANT_OPTION,
    kind: str | None = KIND_OPTION,
    force: bool = typer.Option(
        False, "--force", help="Remove even if other artifacts name it as a parent."
    ),
) -> None:
    """Remove one artifact and its tags; its version number is never reused.

    Example: hoflon store rm polymerization-cstr/critic/v2
    """
    from hoflon_cli.jobs.inventory import scope

    plant, ref = scope(plant, ref)
    result = open_store(ctx).rm(str(ref), kind=kind, plant=plant, force=force)
    if result.children:
        err_console.print(
            f"[yellow]warning:[/] {result.id} was a parent of {', '.join(result.children)}; "
            "their lineage now names a removed artifact"
        )

    def render() -> None:
        tags = f" and its tags {', '.join(result.removed_tags)}" if result.removed_tags else ""
        console.print(f"removed {result.id}{tags}")

    emit(ctx, dataclasses.asdict(result), render)


@app.command("gc")
def gc(
    ctx: typer.Context,
    max_age_minutes: float = typer.Option(
        24 * 60,
        "--max-age-minutes",
        min=0,
        help="Also remove temporary directories untouched this long (owner seemingly alive).",
    ),
) -> None:
    """Remove leftovers of interrupted writes and tags that point at removed artifacts.

    Example: hoflon store gc
    """
    store = open_store(ctx)
    result = store.gc(max_age_seconds=max_age_minutes * 60)

    def render() -> None:
        console.print(
            f"removed {len(result.removed_temp)} abandoned temporary director"
            f"{'y' if len(result.removed_temp) == 1 else 'ies'} and "
            f"{len(result.removed_tags)} dangling tag{'' if len(result.removed_tags) == 1 else 's'}"
            + (f"; {len(result.kept_temp)} write(s) still in progress" if result.kept_temp else "")
        )

    emit(ctx, dataclasses.asdict(result), render)
