"""Where the shipped data lives: `robots/` and `problems/`.

In a source checkout (and an editable install) they sit beside the package; a wheel carries
them inside the package as `btmg_oc/_data/<name>`.
"""

from __future__ import annotations

from pathlib import Path

from btmg_oc.errors import BtmgError

_PACKAGE_DIR = Path(__file__).resolve().parent
_DATA_ROOTS = ("robots", "problems")


def data_dir(name: str) -> Path:
    """Return the folder of shipped data `name` ("robots" or "problems")."""
    if name not in _DATA_ROOTS:
        raise BtmgError(f"data folder: expected one of {_DATA_ROOTS}, got {name!r}")
    for candidate in (_PACKAGE_DIR / "_data" / name, _PACKAGE_DIR.parent / name):
        if candidate.is_dir():
            return candidate
    raise BtmgError(
        f"data folder {name!r}: not found beside the package ({_PACKAGE_DIR.parent / name}) "
        "nor inside it; reinstall btmg-oc"
    )
