"""The store's layout on disk: the names of its directories and bookkeeping files.

Layout under the store root (default ``./artifacts``)::

    <plant>/<kind>/v0001/manifest.json   one committed artifact: its manifest ...
    <plant>/<kind>/v0001/<payload...>    ... and its payload files (read-only)
    <plant>/<kind>/tags.json             user tags of that plant and kind: {"name": version}
    <plant>/<kind>/.highwater            highest version ever committed (never reused)
    <plant>/<kind>/.lock                 fcntl lock serialising commits, tags and removals
    .tmp/                                writes in progress and removals under way

``<plant>`` is a kebab-case plant id (:data:`~hoflon_cli.store.manifest.PLANT_ID_PATTERN`),
``<kind>`` one of :data:`~hoflon_cli.store.manifest.KINDS`. The names are private to the store
package.
"""

from __future__ import annotations

import re

_SLOT_PATTERN = re.compile(r"^v(\d{4,})$")
"""A version slot directory (``v0001``, ``v12345``); group 1 is the version."""

_TEMP_DIR = ".tmp"
_TAGS_FILE = "tags.json"
_HIGHWATER_FILE = ".highwater"
_LOCK_FILE = ".lock"
