"""Every command and group answers --help with an example; the top level lists them; errors are
one line.

The commands are taken from the app itself (its registered commands and groups, recursively), so
a new command is covered without touching this file.
"""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
import typer
from typer.core import TyperGroup
from typer.testing import CliRunner

from hoflon_cli import __version__
from hoflon_cli.cli.main import COMMANDS, app

runner = CliRunner()


def _walk(command, path: tuple[str, ...] = ()):
    """(path, click command) of every command and group under ``command`` (itself excluded)."""
    if isinstance(command, TyperGroup):
        for name, sub in command.commands.items():
            yield (*path, name), sub
            yield from _walk(sub, (*path, name))


ROOT = typer.main.get_command(app)
ALL = dict(_walk(ROOT))
"""Command path (``("store", "list")``) -> click command, for every command of the app."""
TOP_LEVEL = [path[0] for path in ALL if len(path) == 1]
GROUPS = [path for path, command in ALL.items() if isinstance(command, TyperGroup)]


def _text(output: str) -> str:
    """Help text with rich's box characters and line wrapping undone."""
    return " ".join(re.sub(r"[│╭╮╰╯─]", " ", output).split())


def test_the_app_registers_every_known_command() -> None:
    # COMMANDS is the registration table; the store group mounts its own subcommands
    assert set(COMMANDS) | {"store"} == set(TOP_LEVEL)
    assert {"import-data", "shadow"} <= set(TOP_LEVEL)  # the two the old hard-coded list missed
    assert ("store",) in GROUPS
    store = {path[1] for path in ALL if len(path) == 2 and path[0] == "store"}
    assert {"list", "show", "verify", "tag", "untag", "rm", "gc"} <= store


def test_top_level_help_lists_every_command() -> None:
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    text = _text(result.output)
    for name in TOP_LEVEL:
        assert name in text
    assert "Example: hoflon " in text


@pytest.mark.parametrize("path", list(ALL), ids=[" ".join(p) for p in ALL])
def test_every_command_has_help_with_an_example(path: tuple[str, ...]) -> None:
    result = runner.invoke(app, [*path, "--help"])
    assert result.exit_code == 0, result.output
    text = _text(result.output)
    assert "Usage" in text
    assert f"Example: hoflon {' '.join(path)}" in text, text
    for sub in ALL[path].commands if path in GROUPS else ():
        assert sub in text  # a group's help lists its subcommands


@pytest.mark.parametrize("path", list(ALL), ids=[" ".join(p) for p in ALL])
def test_bracketed_help_text_is_shown_not_taken_for_markup(path: tuple[str, ...]) -> None:
    # the app renders help with rich markup: an unescaped "[default: 4]" vanishes from --help
    result = runner.invoke(app, [*path, "--help"])
    text = _text(result.output)
    for param in ALL[path].params:
        shown = _text((param.help or "").replace("\\[", "["))
        if "[" in shown:
            assert shown in text, f"{param.name}: {shown!r} not in the help"


def test_version() -> None:
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0
    assert __version__ in result.output


def test_help_does_not_import_heavy_libraries() -> None:
    code = (
        "import sys\n"
        "from hoflon_cli.cli.main import app\n"
        "heavy = [m for m in ('torch', 'xgboost', 'pandas', 'matplotlib') if m in sys.modules]\n"
        "print(','.join(heavy))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_console_script_reports_errors_in_one_line(tmp_path) -> None:
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("x")
    out = subprocess.run(
        [sys.executable, "-m", "hoflon_cli.cli.main", "--store", str(not_a_dir), "store", "list"],
        capture_output=True,
        text=True,
    )
    assert out.returncode != 0
    assert "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
