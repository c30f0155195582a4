"""Names in the store: plant ids, artifact kinds, tag names, version selectors.

This module owns the checks a name must pass before the store uses it as a directory or a key,
and the small helpers that keep the store's messages on one line. The store is plant-agnostic:
a plant is any kebab-case id (:data:`~hoflon_cli.store.manifest.PLANT_ID_PATTERN`); mapping a
short name such as ``poly`` to its id is the caller's business.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from hoflon_cli.errors import StoreError
from hoflon_cli.store.manifest import KINDS, PLANT_ID_PATTERN

__all__ = [
    "TAG_PATTERN",
    "check_plant_id",
    "check_kind",
    "check_tag_name",
]

TAG_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
"""A user tag: a letter or digit, then up to 63 letters, digits, ``.``, ``_`` or ``-``."""

_VERSION_SELECTOR = re.compile(r"^[vV]?0*(\d+)$")
"""A version selector: ``v3``, ``V3``, ``3``, ``v0003``; group 1 is the number."""


def _quote(text: str) -> str:
    """``'text'`` for messages; control characters escaped so a message stays one line."""
    return f"'{text}'" if str(text).isprintable() else repr(str(text))


def check_plant_id(name: str) -> str:
    """Return ``name`` stripped if it is a kebab-case plant id, else raise a one-line StoreError.

    Only the form is checked: any id such as ``polymerization-cstr`` or ``toy-plant`` is
    accepted, and a short name such as ``poly`` is just another id (resolving aliases is up to
    the caller).

    Raises:
        StoreError: if ``name`` is not a valid kebab-case id.
    """
    text = str(name).strip()
    if not PLANT_ID_PATTERN.match(text):
        raise StoreError(
            f"invalid plant id {_quote(name)} (use a kebab-case id like polymerization-cstr)"
        )
    return text


def check_kind(kind: str) -> str:
    """Return ``kind`` if it is one of the artifact kinds, else raise a one-line StoreError."""
    if kind not in KINDS:
        raise StoreError(f"unknown artifact kind {_quote(kind)} (known: {', '.join(KINDS)})")
    return kind


def check_tag_name(name: str) -> str:
    """Validate a user tag: ``[A-Za-z0-9][A-Za-z0-9._-]{0,63}``, not ``latest``, not ``vN``."""
    if not TAG_PATTERN.match(name):
        raise StoreError(
            f"invalid tag name {_quote(name)} (letters, digits, '.', '_', '-'; up to 64; "
            "starting with a letter or digit)"
        )
    if name.lower() == "latest" or _VERSION_SELECTOR.match(name):
        raise StoreError(f"tag name '{name}' is reserved (it would read as a version or 'latest')")
    return name


def _display(root: Path) -> str:
    """The store root as shown in messages: ``./artifacts`` for a relative ``artifacts``."""
    text = str(root)
    if not root.is_absolute() and not text.startswith("."):
        text = f"./{text}"
    return text


def _short_list(items: Sequence[str], limit: int = 10) -> str:
    """``items`` joined with commas; past ``limit`` items, the first and last three only."""
    if len(items) <= limit:
        return ", ".join(items)
    return ", ".join([*items[:3], "...", *items[-3:]])
