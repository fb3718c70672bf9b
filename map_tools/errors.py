"""The one error type for bad user input (files, fields, keys).

The CLI turns it into a one-line message and exit code 2; anything else is a bug and keeps
its traceback.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from a user: a file, field or key. The message names it."""
