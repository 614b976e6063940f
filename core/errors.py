"""Errors that the CLI turns into exit codes.

`InputError` is bad input from the user or from a file (exit code 2, a message and no
traceback). Anything else escaping a plugin is a plugin failure (exit code 1 in the harness).
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_PLUGIN_FAILED = 1
EXIT_BAD_INPUT = 2


class InputError(ValueError):
    """Bad input: the message names the file, field or value at fault."""


class ParamError(InputError):
    """A representation parameter is unknown or out of range; the message names the field."""


class CaptureError(InputError):
    """A capture folder or file is missing, malformed or escapes its folder."""
