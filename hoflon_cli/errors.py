"""User-facing errors.

Library code raises a subclass of :class:`HoflonError` for anything a user can cause (bad input,
a missing artifact, a tampered file). The CLI turns it into one red line on stderr and a non-zero
exit code; no traceback is shown for these.
"""

from __future__ import annotations

__all__ = [
    "HoflonError",
    "ConfigError",
    "DatasetError",
    "StoreError",
    "ArtifactError",
    "PlantError",
]


class HoflonError(Exception):
    """An error the user can act on. ``str(err)`` is a single line naming the problem."""

    exit_code: int = 2


class ConfigError(HoflonError):
    """An unknown configuration key, a value of the wrong type, or an unreadable config file."""


class DatasetError(HoflonError):
    """A dataset that fails validation (columns, dtypes, NaN, contiguity, plant)."""


class StoreError(HoflonError):
    """The artifact store cannot be used: unknown reference, not writable, not a directory."""


class ArtifactError(StoreError):
    """An artifact is corrupt, tampered with, of another plant/kind, or of an unknown schema."""


class PlantError(HoflonError):
    """An unknown plant, or an action of the wrong length or outside its bounds."""
