"""The project's one exception type for bad input and impossible requests."""

from __future__ import annotations


class BtmgError(ValueError):
    """Raised by every public entry point for bad input or an impossible request.

    The message names the offending field and the expected form, so that a user (or the CLI,
    which prints it and exits with status 2) can act on it without a traceback.
    """
