"""Persistent Optuna storage: a local journal file by default, any Optuna RDB URL for clusters."""

from __future__ import annotations

from pathlib import Path

import optuna
from optuna.storages import JournalStorage, RDBStorage
from optuna.storages.journal import JournalFileBackend, JournalFileOpenLock

from btmg_oc.errors import BtmgError

RDB_SCHEMES = ("sqlite", "postgresql", "mysql")
# User attributes every btmg-oc study has (a campaign's also has "index"); "task" is written last.
STUDY_ATTRS = ("variation", "variation_names", "theta_names", "variation_bounds", "theta_bounds", "task")


def open_storage(storage: str | Path, create: bool = True) -> optuna.storages.BaseStorage:
    """Open `storage`: a journal file path (e.g. `runs/obstacle.journal`) or an RDB URL
    (`sqlite:///file.db`, `postgresql://user@host/db`). `create=False` refuses a missing file."""
    text = str(storage)
    scheme = text.split("://", 1)[0] if "://" in text else None
    if scheme is not None:
        if scheme.split("+", 1)[0] not in RDB_SCHEMES:
            raise BtmgError(
                "storage: expected a journal file path or an RDB URL "
                f"({', '.join(s + '://' for s in RDB_SCHEMES)}), got {text!r}"
            )
        try:
            return RDBStorage(text, engine_kwargs={"pool_pre_ping": True} if not text.startswith("sqlite") else None)
        except Exception as exc:  # SQLAlchemy raises many types for a bad URL or server
            raise BtmgError(f"storage {text!r}: cannot open the database: {str(exc).splitlines()[0]}") from None
    path = Path(text)
    if path.is_dir():
        raise BtmgError(f"storage: expected a journal file path, got the folder {text!r}")
    if not path.exists():
        if not create:
            raise BtmgError(f"storage: no such file {text!r}")
        if not path.parent.exists():
            raise BtmgError(f"storage: the folder {str(path.parent)!r} of {text!r} does not exist")
    if path.exists() and path.stat().st_size > 0:
        _check_journal(path)
    try:
        backend = JournalFileBackend(str(path), lock_obj=JournalFileOpenLock(str(path)))
        journal = JournalStorage(backend)
        journal.get_all_studies()  # reads the log: fails here on a foreign or corrupted file
        return journal
    except (OSError, ValueError, UnicodeDecodeError, KeyError) as exc:
        raise BtmgError(f"storage {text!r}: not an Optuna journal ({type(exc).__name__}: {exc})") from None


def _check_journal(path: Path) -> None:
    """Optuna skips lines it cannot parse; refuse a file whose first record is not Optuna's."""
    import json

    try:
        with path.open("rb") as f:
            record = json.loads(f.readline())
        if not (isinstance(record, dict) and "op_code" in record):
            raise ValueError("the first record has no op_code")
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise BtmgError(f"storage {str(path)!r}: not an Optuna journal ({type(exc).__name__}: {exc})") from None
