"""``hoflon store``: list, show, verify, tag, rm and gc artifacts (placeholder until built)."""

from __future__ import annotations

import typer

from hoflon_cli.cli.common import HoflonGroup

app = typer.Typer(
    cls=HoflonGroup, no_args_is_help=True, help="Inspect and manage the artifact store."
)
