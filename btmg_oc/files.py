"""Writes that cannot tear: a file is written beside its target under a temporary name, flushed
to disk, then renamed onto the target in one step (`os.replace`), so that a reader sees the
old file or the new one, never a part of either, and a failed write (disk full, a file size
limit, an exception in the caller) leaves the old file as it was and no temporary file behind.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from btmg_oc.errors import BtmgError

_MODES = ("w", "wb")


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "wb", encoding: str = "utf-8") -> Iterator[IO]:
    """Open a temporary file beside `path` for writing (`mode` "wb" or "w"; `encoding` for "w")
    and, when the block ends without an exception, flush it to disk (fsync) and rename it onto
    `path`; on any exception remove it, leaving `path` untouched.

    The new file takes the permission bits of the file it replaces (else those a plain `open`
    would give it); a symlink at `path` is followed, so that the link keeps pointing at the new
    file. The folder must exist. An `OSError` on the way (disk full, file too large,
    permissions) becomes a `BtmgError` naming the path.
    """
    if mode not in _MODES:
        raise BtmgError(f"mode: expected one of {', '.join(_MODES)}, got {mode!r}")
    target = Path(os.path.realpath(path))
    if not target.parent.is_dir():
        raise BtmgError(f"path: the folder {str(target.parent)!r} of {str(path)!r} does not exist")
    if target.is_dir():
        raise BtmgError(f"path: expected a file path, got the folder {str(path)!r}")
    temp: Path | None = None
    try:
        fd, temp = _create_temp(target)
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": encoding})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(temp, target)
        temp = None
    except OSError as exc:
        raise BtmgError(
            f"path {str(path)!r}: could not write it ({exc.strerror or exc}); "
            "the file there before, if any, is unchanged"
        ) from exc
    finally:
        if temp is not None:  # the write failed: the old file stays, the temporary one goes
            with contextlib.suppress(OSError):
                os.unlink(temp)
    _sync_folder(target.parent)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write `data` to `path` with `atomic_open`: all of it or, on a failure, nothing (the old
    file stays). Returns `path` as a `Path`."""
    with atomic_open(path, "wb") as f:
        f.write(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write `text` (UTF-8) to `path` with `atomic_open`. Returns `path` as a `Path`."""
    with atomic_open(path, "w") as f:
        f.write(text)
    return Path(path)


def _create_temp(target: Path) -> tuple[int, Path]:
    """A new file beside `target` (a hidden name: `.NAME.RANDOM.tmp`), opened for writing, with
    the mode bits of `target` where it exists (else 0o666 less the umask, as `open` gives)."""
    try:
        mode = target.stat().st_mode & 0o7777
    except FileNotFoundError:
        mode = None
    while True:
        # 200 characters of the name at most: the random part and the suffix must fit in 255.
        temp = target.with_name(f".{target.name[:200]}.{secrets.token_hex(4)}.tmp")
        try:
            fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        if mode is not None:
            try:
                os.chmod(fd, mode)
            except OSError:
                os.close(fd)
                os.unlink(temp)
                raise
        return fd, temp


def _sync_folder(folder: Path) -> None:
    """Flush the folder's entry for the rename to disk, where the system allows it (best effort:
    the rename itself is atomic either way)."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def save_figure(fig, stem: Path, dpi: int = 130) -> list[Path]:
    """A Matplotlib figure as `stem`.png and `stem`.svg, each written whole or not at all, and
    the same bytes for the same figure (no date in the SVG, its element ids from a fixed salt),
    so that a rewritten report changes only where its content does."""
    import matplotlib

    paths = []
    with matplotlib.rc_context({"svg.hashsalt": "btmg-oc"}):
        for ext in ("png", "svg"):
            path = Path(stem).with_suffix(f".{ext}")
            with atomic_open(path, "wb") as f:
                fig.savefig(f, format=ext, dpi=dpi, metadata={"Date": None} if ext == "svg" else None)
            paths.append(path)
    return paths
