"""C code of CasADi functions, compiled once into shared libraries in a cache folder.

The library's name holds a hash of its source and compiler flags, so a changed function is
compiled anew and an unchanged one is loaded at once; a library is written under a temporary
name and renamed into place, so processes compiling the same source at once never load a torn
file. The cache folder is `$BTMG_OC_CACHE/<kind>` (default `~/.cache/btmg-oc/<kind>`).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
from pathlib import Path

from btmg_oc.errors import BtmgError


def find_compiler() -> str | None:
    """The C compiler used for code generation: $CC, else gcc, cc or clang on PATH."""
    for name in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def cache_folder(kind: str, override: str | Path | None = None) -> Path:
    """Where compiled libraries of `kind` ("ocp", "impedance") are kept: `override`, else
    `$BTMG_OC_CACHE/<kind>`, else `~/.cache/btmg-oc/<kind>`."""
    if override is not None:
        return Path(override)
    root = os.environ.get("BTMG_OC_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "btmg-oc") / kind


def compiled_library(source: Path, stem: str, folder: Path, flags: tuple[str, ...] = ("-O1",), what: str = "") -> Path:
    """The shared library of the C file `source`, `folder/<stem>_<hash>.so`, compiled with
    `flags` unless a library of the same source and flags is there already (then no compiler
    is needed). `what` names the caller in the error a missing compiler or a failed
    compilation raises."""
    text = source.read_bytes()
    digest = hashlib.sha256(text + "".join(flags).encode()).hexdigest()[:20]
    library = folder / f"{stem}_{digest}.so"
    if library.is_file():
        return library
    compiler = find_compiler()
    if compiler is None:
        raise BtmgError(f"{what or 'code generation'}: needs a C compiler (gcc, cc or clang, or $CC); none was found")
    folder.mkdir(parents=True, exist_ok=True)
    partial = folder / f".{stem}_{digest}.{os.getpid()}.so"
    result = subprocess.run(
        [compiler, "-fPIC", "-shared", *flags, str(source), "-o", str(partial)], capture_output=True, text=True
    )
    if result.returncode != 0:
        raise BtmgError(f"{what or 'code generation'}: {compiler} failed: {result.stderr.strip()[:400]}")
    os.replace(partial, library)
    return library
