"""The ``hoflon`` command line: the top-level app and how the subcommands are mounted.

Each subcommand lives in a module of this package and is registered here (:data:`COMMANDS`).
A command parses its options, makes one call into :mod:`hoflon_cli.jobs` and renders the
result. Heavy libraries (torch, xgboost, pandas) are imported inside the jobs, never at module
level, so ``hoflon --help`` is quick.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click
import typer
from rich.markup import escape

from hoflon_cli import __version__
from hoflon_cli.cli.common import (
    CLICK_ERRORS,
    CliState,
    HoflonGroup,
    err_console,
    report_click_error,
)

__all__ = ["app", "main", "COMMANDS"]

app = typer.Typer(
    name="hoflon",
    cls=HoflonGroup,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
    help=(
        "HOFLON: learn a controller from historical start-up / grade-change logs.\n\n"
        "Offline: generate-data -> train-critic, train-aae (and train-iql). "
        "Online: control -> report. Every step reads and writes a versioned artifact store."
    ),
    epilog="Example: hoflon generate-data --plant paper --runs 100",
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"hoflon {__version__}")
        raise typer.Exit()


@app.callback()
def root(
    ctx: typer.Context,
    store: Path = typer.Option(
        None,
        "--store",
        envvar="HOFLON_STORE",
        help="Artifact store directory (default ./artifacts, or $HOFLON_STORE).",
        show_default=False,
    ),
    json_output: bool = typer.Option(
        False, "--json", help="Print machine-readable JSON on stdout instead of tables."
    ),
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Show the version and exit."
    ),
) -> None:
    """Global options shared by every subcommand."""
    ctx.obj = CliState(
        store_path=store if store is not None else Path("artifacts"), json=json_output
    )


COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("data_cmd", "simulate"),
    "generate-data": ("data_cmd", "generate_data"),
    "train-critic": ("train_cmd", "train_critic"),
    "train-aae": ("train_cmd", "train_aae"),
    "train-iql": ("train_cmd", "train_iql"),
    "control": ("control_cmd", "control"),
    "report": ("report_cmd", "report"),
    "import-data": ("realplant_cmd", "import_data"),
    "shadow": ("realplant_cmd", "shadow"),
    "serve": ("live_cmd", "serve"),
    "plant-server": ("live_cmd", "plant_server"),
    "stress": ("stress_cmd", "stress"),
    "tune": ("tune_cmd", "tune"),
}
"""Command name -> (module of ``hoflon_cli.cli``, function). The names never change."""


def _register() -> None:
    import importlib

    from hoflon_cli.cli import store_cmd

    for name, (module, function) in COMMANDS.items():
        command = getattr(importlib.import_module(f"hoflon_cli.cli.{module}"), function)
        app.command(name)(command)
    app.add_typer(store_cmd.app, name="store")


_register()


def main() -> None:
    """Console-script entry point."""
    try:
        code = app(standalone_mode=False)
    except (click.exceptions.Exit, typer.Exit) as exit_:
        sys.exit(exit_.exit_code)
    except (click.exceptions.Abort, typer.Abort):
        err_console.print("[bold red]aborted[/]")
        sys.exit(130)
    except CLICK_ERRORS as err:  # a usage error outside a subcommand (e.g. a bad global option)
        sys.exit(report_click_error(err))
    except KeyboardInterrupt:
        err_console.print("[bold red]interrupted[/]")
        sys.exit(130)
    except Exception as err:  # noqa: BLE001 - errors outside a command (e.g. during parsing)
        if os.environ.get("HOFLON_DEBUG"):
            raise
        first = (str(err).strip().splitlines() or [""])[0]
        err_console.print(f"[bold red]error:[/] {type(err).__name__}: {escape(first)}")
        sys.exit(1)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":  # pragma: no cover
    main()
