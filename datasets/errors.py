"""Project exceptions: errors a user can fix, with one-line messages naming file and fix.

The CLI catches :class:`S2CError` and prints ``error: <message>`` without a traceback,
exiting with status 2 (STYLE.md rule 10).
"""

from __future__ import annotations


class S2CError(Exception):
    """Base class for user-facing errors (bad input, missing files, wrong versions)."""


class InputFormatError(S2CError):
    """An input file or folder does not follow the format it claims to have."""


class FormatVersionError(S2CError):
    """A shard folder was written by another format version."""


class ConfigError(S2CError):
    """A configuration value is invalid."""
