"""Progress bars for long work (campaigns, studies): tqdm's bar with its rate and ETA on a
terminal; where stderr is a log instead (a study under `nohup`, a CI job), the same line once a
minute, each on a line of its own, from two minutes on, so that a short command writes nothing
there and a long one shows how far it is.
"""

from __future__ import annotations

import re
import sys
from typing import TextIO

from tqdm import tqdm

# A log line: at most one a minute, the first after two minutes.
LOG_INTERVAL_S = 60.0
LOG_DELAY_S = 120.0
_CONTROL = re.compile(r"\x1b\[[0-9;]*[A-Za-z]|\r")


class _Lines:
    """A file for tqdm that turns its redraws (carriage returns, cursor moves) into lines."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream

    def write(self, text: str) -> None:
        line = _CONTROL.sub("", text).strip()
        if line:
            self.stream.write(line + "\n")

    def flush(self) -> None:
        self.stream.flush()


def _logging_to_a_file() -> bool:
    # Jupyter's stderr is no terminal either, but it draws tqdm's redraws in place.
    return not sys.stderr.isatty() and "ipykernel" not in sys.modules


def progress_bar(*, enabled: bool = True, terminal_only: bool = False, **kwargs) -> tqdm:
    """A tqdm bar (`kwargs`: total, desc, unit, initial, position, leave, ...), or a disabled
    one when not `enabled`. On a log, `terminal_only` bars (one per variation, say) are left
    out and the others become log lines (`LOG_INTERVAL_S`, `LOG_DELAY_S`)."""
    if not enabled:
        return tqdm(total=kwargs.get("total"), disable=True)
    if not _logging_to_a_file():
        # Redrawn at every update: a trial or an episode takes 0.05 s or more, and tqdm's
        # default 0.1 s minimum would skip the fast ones (a bar that jumps trials).
        return tqdm(dynamic_ncols=True, mininterval=0.0, miniters=1, **kwargs)
    if terminal_only:
        return tqdm(total=kwargs.get("total"), disable=True)
    for key in ("position", "leave"):
        kwargs.pop(key, None)
    return tqdm(file=_Lines(sys.stderr), mininterval=LOG_INTERVAL_S, delay=LOG_DELAY_S, ascii=True, ncols=110, **kwargs)
