"""Persistent Optuna storage: a local journal file by default, any Optuna RDB URL for clusters."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from btmg_oc.errors import BtmgError
from btmg_oc.validation import writable_folder

if TYPE_CHECKING:  # Optuna loads where a storage is opened: a fit from a dataset file needs none
    import optuna

RDB_SCHEMES = ("sqlite", "postgresql", "mysql")
# User attributes every btmg-oc study has (a campaign's also has "index"); "task" is written last.
STUDY_ATTRS = ("variation", "variation_names", "theta_names", "variation_bounds", "theta_bounds", "task")


# The libraries a storage's own errors come from (Optuna wraps the others' in its own).
STORAGE_LIBRARIES = ("optuna", "sqlalchemy", "psycopg", "sqlite3")
# SQLite's primary result codes for a disk that is full or refuses a write (a file-size limit).
_SQLITE_IOERR, _SQLITE_FULL = 10, 13


class StorageFailure(Exception):
    """A storage library's error while a command ran (a stopped server, a read-only file) as
    one value that crosses a process boundary whole: `cause` is the innermost error's
    "type: first line" (a process pool hands an exception back without its chain, and
    Optuna's own wrapper says only that a commit failed)."""

    def __init__(self, cause: str) -> None:
        super().__init__(cause)
        self.cause = cause

    def __reduce__(self):
        return (StorageFailure, (self.cause,))

    def message(self, storage: object = None) -> str:
        """The one line a user sees: the storage, the cause and what to do."""
        where = f"storage {str(storage)!r}" if storage else "storage"
        return (
            f"{where}: the database failed ({self.cause}); fix it (a stopped server, a read-only "
            "file) and rerun the same command to resume"
        )


def is_storage_error(exc: BaseException) -> bool:
    """Whether `exc` was raised by a storage library (`STORAGE_LIBRARIES`)."""
    return type(exc).__module__.split(".")[0] in STORAGE_LIBRARIES


def _innermost(exc: BaseException) -> BaseException:
    seen = {id(exc)}
    while (cause := exc.__cause__ or exc.__context__) is not None and id(cause) not in seen:
        exc = cause
        seen.add(id(exc))
    return exc


def storage_failure(exc: BaseException) -> StorageFailure:
    """`exc`, a storage library's error, as a `StorageFailure` naming its innermost cause."""
    root = _innermost(exc)
    kind = type(root)
    name = kind.__qualname__ if kind.__module__ == "builtins" else f"{kind.__module__}.{kind.__qualname__}"
    text = str(root).strip()
    return StorageFailure(f"{name}: {text.splitlines()[0]}" if text else name)


def _sqlite_disk_fault(exc: BaseException) -> bool:
    """Whether SQLite itself failed for the disk: full, or a write it refused (SQLITE_FULL,
    SQLITE_IOERR and its extended codes), by its result code."""
    import sqlite3

    cause: BaseException | None = exc
    seen: set[int] = set()
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, sqlite3.Error) and getattr(cause, "sqlite_errorcode", None) is not None:
            return cause.sqlite_errorcode & 0xFF in (_SQLITE_IOERR, _SQLITE_FULL)
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__
    return False


def open_storage(storage: str | Path, create: bool = True, read_only: bool = False) -> optuna.storages.BaseStorage:
    """Open `storage`: a journal file path (e.g. `runs/obstacle.journal`) or an RDB URL
    (`sqlite:///file.db`, `postgresql://user@host/db`). `create=False` refuses a missing file.
    `read_only`: the caller only reads; a journal that this user may not write (a read-only
    file or folder) is then read from a private copy, which is never written back."""
    text = str(storage)
    scheme = text.split("://", 1)[0] if "://" in text else None
    if scheme is not None:
        if scheme.split("+", 1)[0] not in RDB_SCHEMES:
            raise BtmgError(
                "storage: expected a journal file path or an RDB URL "
                f"({', '.join(s + '://' for s in RDB_SCHEMES)}), got {text!r}"
            )
        if scheme.startswith("sqlite") and text.split("://", 1)[1] in ("", "/", "/:memory:"):
            raise BtmgError(
                f"storage {text!r}: an in-memory SQLite database keeps nothing after the process ends; "
                "expected a file (sqlite:///FILE.db) or a journal file path"
            )
        if scheme.startswith("sqlite") and not read_only:
            _check_sqlite_writable(text)
        from optuna.storages import RDBStorage

        try:
            return RDBStorage(text, engine_kwargs={"pool_pre_ping": True} if not text.startswith("sqlite") else None)
        except Exception as exc:  # SQLAlchemy raises many types for a bad URL or server
            first = str(exc).splitlines()[0]
            advice = (
                "; free some space or raise the file-size limit (ulimit -f), and rerun the same command"
                if _sqlite_disk_fault(exc)  # a full disk or a file-size limit met while SQLite sets the file up
                else ""
            )
            raise BtmgError(f"storage {text!r}: cannot open the database: {first}{advice}") from None
    path = Path(text)
    if path.is_dir():
        raise BtmgError(f"storage: expected a journal file path, got the folder {text!r}")
    if not path.exists():
        if not create:
            raise BtmgError(f"storage: no such file {text!r}")
        if not path.parent.exists():
            raise BtmgError(f"storage: the folder {str(path.parent)!r} of {text!r} does not exist")
    folder = path.parent if str(path.parent) else Path(".")
    # Optuna writes a lock file beside the journal for every append: the folder must take it.
    if not writable_folder(folder) or (path.exists() and not os.access(path, os.R_OK | os.W_OK)):
        if read_only and path.exists() and os.access(path, os.R_OK):
            return _read_only_copy(path)
        raise BtmgError(f"storage {text!r}: not writable (the journal and its folder must be); use another path")
    if path.exists() and path.stat().st_size > 0:
        _check_journal(path)
        heal_journal(path)
    return _open_journal(path, text)


def _open_journal(path: Path, shown: str) -> optuna.storages.BaseStorage:
    """The journal file `path`, its log read once (a foreign or corrupted file fails here,
    named as `shown`)."""
    from btmg_oc.learn.journal import TrialSyncedJournal

    try:
        journal = TrialSyncedJournal(str(path))
        journal.get_all_studies()
        return journal
    except (OSError, ValueError, UnicodeDecodeError, KeyError, RecursionError, MemoryError) as exc:
        raise BtmgError(f"storage {shown!r}: not an Optuna journal ({type(exc).__name__}: {exc})") from None


def storage_file(storage: str | Path) -> Path:
    """The file a storage keeps its data in: a journal's path, or an sqlite:/// URL's file
    (sqlite:///rel.db, sqlite:////abs.db)."""
    text = str(storage)
    return Path(text.split("://", 1)[1][1:]) if text.startswith("sqlite") and "://" in text else Path(text)


def _check_sqlite_writable(url: str) -> None:
    """Refuse, before any trial runs, an SQLite file that this user may not write, or whose
    folder does not take SQLite's journal file: every write would fail (reading works)."""
    path = storage_file(url)
    folder = path.parent if str(path.parent) else Path(".")
    if (path.exists() and not os.access(path, os.R_OK | os.W_OK)) or (folder.exists() and not writable_folder(folder)):
        raise BtmgError(
            f"storage {url!r}: the SQLite file or its folder is read-only (a write also makes a journal file "
            "beside it); make both writable or use another storage, and rerun the same command"
        )


def _read_only_copy(path: Path) -> optuna.storages.BaseStorage:
    """The journal `path` read from a copy in a private temporary folder (kept with the
    storage object, removed with it): Optuna's journal backend opens its file for appends."""
    folder = tempfile.TemporaryDirectory(prefix="btmg-oc-journal-")
    copy = Path(folder.name) / path.name
    shutil.copyfile(path, copy)
    _check_journal(copy)
    cut = cut_partial_line(copy)
    if cut:
        print(
            f"btmg-oc: warning: storage {str(path)!r}: read without a partial last record ({cut} bytes); the file "
            "itself is read-only and stays as it is",
            file=sys.stderr,
        )
    journal = _open_journal(copy, str(path))
    journal._btmg_copy = folder  # type: ignore[attr-defined]  # the copy lives as long as the storage
    return journal


def cut_partial_line(path: Path) -> int:
    """Repair the last line of a line-per-record (JSON) file that has no newline: a whole
    record (it parses as a JSON object: the write finished, only its newline is missing)
    gets its newline; anything else (left by a crash or a full disk mid-write) is cut off.
    Returns the bytes cut (0: nothing lost)."""
    with path.open("rb+") as f:
        size = f.seek(0, os.SEEK_END)
        if size == 0:
            return 0
        f.seek(size - 1)
        if f.read(1) == b"\n":
            return 0
        # Search backwards for the last newline, a block at a time.
        end, keep = size, 0
        while end > 0:
            start = max(0, end - 65536)
            f.seek(start)
            block = f.read(end - start)
            i = block.rfind(b"\n")
            if i >= 0:
                keep = start + i + 1
                break
            end = start
        if _whole_record(f, keep, size):
            f.seek(size)
            f.write(b"\n")
            cut = 0
        else:
            f.truncate(keep)
            cut = size - keep
        f.flush()
        os.fsync(f.fileno())
        return cut


# A last line longer than this is not parsed to see if it is whole: it is cut (no record
# that btmg-oc or Optuna writes comes near it).
_MAX_RECORD_BYTES = 16 * 2**20


def _whole_record(f, start: int, end: int) -> bool:
    if end - start > _MAX_RECORD_BYTES:
        return False
    f.seek(start)
    try:
        return isinstance(json.loads(f.read(end - start)), dict)
    except (ValueError, RecursionError):
        return False


def heal_journal(path: Path) -> int:
    """Cut a partial last record off the journal `path` under Optuna's own append lock (so
    that no writer is mid-record), with one warning line on stderr; the trials finished
    before it are kept. Returns the bytes cut."""
    from optuna.storages.journal import JournalFileOpenLock

    lock = JournalFileOpenLock(str(path))
    lock.acquire()
    try:
        cut = cut_partial_line(path)
    finally:
        lock.release()
    if cut:
        print(
            f"btmg-oc: warning: storage {str(path)!r}: cut a partial last record ({cut} bytes) left by an "
            "interruption; the trials finished before it are kept",
            file=sys.stderr,
        )
    return cut


def _check_journal(path: Path) -> None:
    """Optuna skips lines it cannot parse; refuse a file whose first record is not Optuna's."""
    try:
        with path.open("rb") as f:
            line = f.readline(_MAX_RECORD_BYTES + 1)
        if len(line) > _MAX_RECORD_BYTES:
            raise ValueError(f"the first record is over {_MAX_RECORD_BYTES} bytes long")
        record = json.loads(line)
        if not (isinstance(record, dict) and "op_code" in record):
            raise ValueError("the first record has no op_code")
    except RecursionError:
        raise BtmgError(f"storage {str(path)!r}: not an Optuna journal (its first record is nested too deep)") from None
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise BtmgError(f"storage {str(path)!r}: not an Optuna journal ({type(exc).__name__}: {exc})") from None


@contextmanager
def campaign_lock(storage: str | Path) -> Iterator[None]:
    """Hold the journal `storage` exclusively while a campaign runs on it:
    a second campaign on it at the same time (whose workers would race for the same trials)
    is refused, naming the process that holds it. The operating system drops the lock when
    that process ends, however it ends. RDB URLs take no lock here."""
    text = str(storage)
    if "://" in text:
        yield
        return
    # The lock is the journal's own inode (every name of it, symlink or hard link, is the same
    # lock); `<journal>.campaign` beside its resolved path says who holds it.
    journal = Path(text).resolve()
    fd = os.open(journal, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise BtmgError(
                f"storage {text!r}: a campaign is running on it ({_lock_holder(journal)}); wait for it to end, "
                "or use another storage"
            ) from None
        note = Path(str(journal) + ".campaign")
        note.write_text(f"process {os.getpid()}: {' '.join(sys.argv)}")
        yield
    finally:
        os.close(fd)


def _lock_holder(journal: Path) -> str:
    try:
        return Path(str(journal) + ".campaign").read_text(errors="replace")[:4096].strip() or "another process"
    except OSError:
        return "another process"
