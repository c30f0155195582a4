"""Which function implements each top-level subcommand.

Every command module defines plain typer command functions; this table mounts them under the
user's command names (which never change). A capability that is not built yet is mounted as a
placeholder that says so in one line and exits non-zero.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import typer

from hoflon_cli.errors import HoflonError

__all__ = ["COMMANDS"]

# command name -> (module, function name, one-line summary used by the placeholder)
_TABLE: dict[str, tuple[str, str, str]] = {
    "simulate": ("hoflon_cli.cli.data_cmd", "simulate", "Run one closed-loop episode of a plant."),
    "generate-data": (
        "hoflon_cli.cli.data_cmd",
        "generate_data",
        "Generate a historical PI dataset artifact.",
    ),
    "train-critic": ("hoflon_cli.cli.train_cmd", "train_critic", "Train the XGBoost Q-critic."),
    "train-aae": ("hoflon_cli.cli.train_cmd", "train_aae", "Train the adversarial autoencoder."),
    "train-iql": ("hoflon_cli.cli.train_cmd", "train_iql", "Train the IQL baseline policy."),
    "control": ("hoflon_cli.cli.control_cmd", "control", "Closed-loop evaluation of a strategy."),
    "report": ("hoflon_cli.cli.report_cmd", "report", "Comparison table and figures."),
    "import-data": (
        "hoflon_cli.cli.realplant_cmd",
        "import_data",
        "Import a plant's historian log as a dataset.",
    ),
    "shadow": (
        "hoflon_cli.cli.realplant_cmd",
        "shadow",
        "Replay logged episodes: what HOFLON would have done.",
    ),
}

_PLACEHOLDER_SETTINGS = {"allow_extra_args": True, "ignore_unknown_options": True}


def _placeholder(name: str, summary: str) -> Callable[..., None]:
    def command(ctx: typer.Context) -> None:
        raise HoflonError(f"'hoflon {name}' is not available in this version yet")

    command.__doc__ = f"{summary} (not available in this version yet)"
    command.__name__ = name.replace("-", "_")
    return command


def _load() -> dict[str, tuple[Callable[..., Any], dict[str, Any]]]:
    table: dict[str, tuple[Callable[..., Any], dict[str, Any]]] = {}
    for name, (module_name, func_name, summary) in _TABLE.items():
        try:
            module = importlib.import_module(module_name)
            func = getattr(module, func_name)
        except ModuleNotFoundError as err:
            if err.name != module_name:  # a real import error inside a built command: surface it
                raise
            table[name] = (
                _placeholder(name, summary),
                {"context_settings": _PLACEHOLDER_SETTINGS, "add_help_option": True},
            )
        else:
            table[name] = (func, {})
    return table


COMMANDS = _load()
