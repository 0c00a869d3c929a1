"""The project's one exception type for bad input and impossible requests."""

from __future__ import annotations

import re

# user:password@ in a URL (an RDB storage URL such as postgresql://btmg:S3cret@host/db).
_URL_PASSWORD = re.compile(r"(?P<head>\b[a-zA-Z][a-zA-Z0-9+.-]*://[^\s:/@'\"]*:)(?P<secret>[^\s@'\"]*)(?P<tail>@)")


def mask_secrets(text: str) -> str:
    """`text` with the password of every URL in it shown as `***`
    (postgresql://btmg:***@127.0.0.1/db)."""
    return _URL_PASSWORD.sub(r"\g<head>***\g<tail>", text)


class BtmgError(ValueError):
    """Raised by every public entry point for bad input or an impossible request.

    The message names the offending field and the expected form, so that a user (or the CLI,
    which prints it and exits with status 2) can act on it without a traceback. A password
    in a URL of the message is masked (`mask_secrets`), so no error shows one.
    """

    def __init__(self, *args: object) -> None:
        super().__init__(*(mask_secrets(a) if isinstance(a, str) else a for a in args))
