"""The journal file storage: Optuna's `JournalStorage` over its file backend, written to disk
(fsync) once per finished trial instead of once per record.

A trial of a study writes about 15 records (its creation, one per parameter, its user and
system attributes, its state). Optuna's file backend flushes each to disk with `fsync`, a few
milliseconds apiece, which makes the storage as costly as the GP sampler's ask. Here every
record is still written to the file at once, under Optuna's lock, so other processes and a
killed process's successor see it exactly as before; only the `fsync` waits for a write that
matters: a trial's state (finished, failed, popped from the queue), a finished trial added
whole, and any study-level write. One `fsync` carries every earlier record of the file to
disk too, so what a finished trial is made of is on disk before its finish is reported. An
operating-system crash may lose the records of a trial still running, which a resumed
study redoes anyway (a partial last record is cut when the journal is opened again).
"""

from __future__ import annotations

import json
import os
from typing import Any

from optuna.storages import JournalStorage
from optuna.storages.journal import JournalFileBackend, JournalFileOpenLock
from optuna.trial import FrozenTrial, TrialState


class DeferredSyncFile(JournalFileBackend):
    """Optuna's journal file format and append lock; an append is written and flushed to the
    operating system, and reaches the disk at the next `sync()`."""

    def __init__(self, path: str) -> None:
        self.path = path
        self._append_lock = JournalFileOpenLock(path)
        super().__init__(path, lock_obj=self._append_lock)

    def append_logs(self, logs: list[dict[str, Any]]) -> None:
        text = "\n".join(json.dumps(log, separators=(",", ":")) for log in logs) + "\n"
        self._append_lock.acquire()
        try:
            with open(self.path, "ab") as f:
                f.write(text.encode("utf-8"))
                f.flush()
        finally:
            self._append_lock.release()

    def sync(self) -> None:
        """Carry everything written to the file so far to disk (every process's appends)."""
        fd = os.open(self.path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


class TrialSyncedJournal(JournalStorage):
    """A `JournalStorage` over a `DeferredSyncFile` that syncs after the writes a resumed run
    relies on (see the module docstring) and leaves a running trial's details to the next."""

    def __init__(self, path: str) -> None:
        self.file = DeferredSyncFile(path)
        super().__init__(self.file)

    def create_new_study(self, *args: Any, **kwargs: Any) -> int:
        out = super().create_new_study(*args, **kwargs)
        self.file.sync()
        return out

    def delete_study(self, study_id: int) -> None:
        super().delete_study(study_id)
        self.file.sync()

    def set_study_user_attr(self, study_id: int, key: str, value: Any) -> None:
        super().set_study_user_attr(study_id, key, value)
        self.file.sync()

    def set_study_system_attr(self, study_id: int, key: str, value: Any) -> None:
        super().set_study_system_attr(study_id, key, value)
        self.file.sync()

    def create_new_trial(self, study_id: int, template_trial: FrozenTrial | None = None) -> int:
        out = super().create_new_trial(study_id, template_trial)
        if template_trial is not None and template_trial.state != TrialState.RUNNING:
            self.file.sync()  # a finished trial added whole, or one enqueued
        return out

    def set_trial_state_values(self, trial_id: int, state: TrialState, values: Any = None) -> bool:
        out = super().set_trial_state_values(trial_id, state, values)
        self.file.sync()
        return out
