"""Shared CLI plumbing: global state, output, progress, error handling.

This is the only layer (with the other ``hoflon_cli.cli`` modules) that imports typer and rich.
Commands are thin: parse options -> one library call -> print. Results go to stdout (JSON with
``--json``), progress and chatter to stderr.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click
import typer
from rich.console import Console
from rich.markup import escape

from hoflon_cli.errors import HoflonError

__all__ = [
    "CliState",
    "HoflonGroup",
    "console",
    "err_console",
    "get_state",
    "emit",
    "progress",
    "open_store",
    "resolve_plant",
    "key_value_table",
    "stored",
    "interactive",
    "CLICK_ERRORS",
    "report_click_error",
]

# Off a terminal (pipes, CI, `make`), rich would wrap tables at 80 columns; give them room.
console = Console(highlight=False, soft_wrap=True, width=None if sys.stdout.isatty() else 120)
err_console = Console(
    stderr=True, highlight=False, soft_wrap=True, width=None if sys.stderr.isatty() else 120
)


@dataclass
class CliState:
    """Options of the top-level ``hoflon`` command, shared by every subcommand."""

    store_path: Path
    json: bool = False


def get_state(ctx: typer.Context) -> CliState:
    """The global state set by the top-level callback (defaults when a command runs alone)."""
    root = ctx.find_root()
    if isinstance(root.obj, CliState):
        return root.obj
    state = CliState(store_path=Path(os.environ.get("HOFLON_STORE", "artifacts")))
    root.obj = state
    return state


def interactive() -> bool:
    """True when progress bars make sense: stderr is a terminal and we are not under CI."""
    return err_console.is_terminal and not os.environ.get("CI")


def emit(ctx: typer.Context, data: Any, render: Callable[[], None] | None = None) -> None:
    """Print a command's result: JSON on stdout with ``--json``, else ``render()`` (rich)."""
    if get_state(ctx).json or render is None:
        from hoflon_cli.jsonable import to_jsonable

        sys.stdout.write(json.dumps(to_jsonable(data), indent=2, sort_keys=False) + "\n")
        sys.stdout.flush()
    else:
        render()


@contextmanager
def progress(description: str, total: int | None) -> Iterator[Callable[..., None]]:
    """A progress bar on stderr when interactive; otherwise a silent callback.

    Yields ``advance(n=1, **fields)``; extra keyword fields (e.g. losses) are shown after the bar.
    """
    if not interactive():
        yield lambda n=1, **fields: None
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[info]}"),
        console=err_console,
        transient=False,
    ) as bar:
        task = bar.add_task(description, total=total, info="")

        def advance(n: int = 1, **fields: Any) -> None:
            info = "  ".join(
                f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in fields.items()
            )
            bar.update(task, advance=n, info=info)

        yield advance


def open_store(ctx: typer.Context, *, create: bool = True) -> Any:
    """The artifact store named by ``--store`` / ``$HOFLON_STORE``."""
    from hoflon_cli.jobs.store import open_store as open_at

    return open_at(get_state(ctx).store_path, create=create)


def resolve_plant(ctx: typer.Context, name: str) -> Any:
    """The plant definition a ``--plant`` value names (built-in, description file, imported)."""
    from hoflon_cli.jobs.plants import resolve_plant as resolve

    return resolve(name, get_state(ctx).store_path)


def key_value_table(title: str, rows: list[tuple[str, str]]) -> None:
    """Print a two-column (what, value) summary table to stdout."""
    from rich.table import Table

    table = Table(title=title, show_header=False, title_justify="left")
    table.add_column("what", style="bold")
    table.add_column("value", justify="right")
    for what, value in rows:
        table.add_row(what, value)
    console.print(table)


def stored(artifact: Any) -> None:
    """Say on stderr where an artifact was stored."""
    err_console.print(f"stored in {artifact.path}")


def _one_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__


def _click_classes(name: str) -> tuple[type[BaseException], ...]:
    """``click.exceptions.<name>`` and the class of that name in the click typer raises.

    typer >= 0.29 vendors its own copy of click, whose exceptions are not click's; the vendored
    classes are found through the MRO of the public ``typer.BadParameter``.
    """
    own = getattr(click.exceptions, name)
    vendored = next((c for c in typer.BadParameter.__mro__ if c.__name__ == name), own)
    return tuple(dict.fromkeys((own, vendored)))


CLICK_ERRORS = _click_classes("ClickException")
"""Click's error classes (usage errors, bad option values), of click and of typer's click."""
_USAGE_ERRORS = _click_classes("UsageError")
_CONTROL_FLOW = (
    click.exceptions.Exit,
    click.exceptions.Abort,
    typer.Exit,
    typer.Abort,
)


def _fail(message: str) -> None:
    """Print one red ``error:`` line on stderr (the message is shown literally, not as markup)."""
    err_console.print(f"[bold red]error:[/] {escape(message)}")


def report_click_error(err: BaseException) -> int:
    """Print a click usage/parameter error in one line on stderr; returns its exit code."""
    code = int(getattr(err, "exit_code", 2))
    if type(err).__name__ == "NoArgsIsHelpError":  # 'hoflon' alone: the help is the answer
        if str(getattr(err, "message", "")).strip():  # typer's rich help is printed already
            err.show()  # type: ignore[attr-defined]
        return code
    format_message = getattr(err, "format_message", None)
    text = format_message() if callable(format_message) else str(err)
    lines = str(text).strip().splitlines()
    message = lines[0] if lines else type(err).__name__
    ctx = getattr(err, "ctx", None)
    if ctx is not None and isinstance(err, _USAGE_ERRORS):
        message += f" (see '{ctx.command_path} --help')"
    _fail(message)
    return code


class HoflonGroup(typer.core.TyperGroup):
    """Click group that turns user-facing errors into one red line and a non-zero exit.

    Doing this in the group (not only in ``main()``) means typer's ``CliRunner`` sees exactly
    what a user sees. Exits are raised as ``typer.Exit``, which typer turns into the exit code.
    """

    def invoke(self, ctx: Any) -> Any:  # typer >= 0.29 passes its own click.Context
        try:
            return super().invoke(ctx)
        except _CONTROL_FLOW:
            raise
        except CLICK_ERRORS as err:
            raise typer.Exit(report_click_error(err)) from None
        except HoflonError as err:
            _fail(_one_line(err))
            raise typer.Exit(err.exit_code) from None
        except PermissionError as err:
            _fail(f"permission denied: {err.filename or err}")
            raise typer.Exit(2) from None
        except OSError as err:
            where = f": {err.filename}" if getattr(err, "filename", None) else ""
            _fail(f"{err.strerror or _one_line(err)}{where}")
            raise typer.Exit(2) from None
        except KeyboardInterrupt:
            err_console.print("[bold red]interrupted[/]")
            raise typer.Exit(130) from None
        except Exception as err:  # noqa: BLE001 - last line of defence: no tracebacks for users
            if os.environ.get("HOFLON_DEBUG"):
                raise
            err_console.print(
                f"[bold red]internal error:[/] {escape(type(err).__name__)}: "
                f"{escape(_one_line(err))} (set HOFLON_DEBUG=1 for a traceback)"
            )
            raise typer.Exit(1) from None
