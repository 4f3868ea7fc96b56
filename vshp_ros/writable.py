"""Early checks of the paths a command will write (`vshp run --out`, `vshp node --report`), so
that a path that cannot be written is bad input (exit 2, one line naming the flag) before any
process starts, not an OSError traceback after the run.

Names are checked against the file system's limits (NAME_MAX, PATH_MAX) with the suffixes the
run adds (`<out>.partial`, `<out>.lock`); a file is probed by creating it (and removing it
again) or, if it exists, by opening it for appending, which writes nothing.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

from .errors import InputError

QUOTE_CHARS = 100


def _clip(text: str) -> str:
    return text if len(text) <= QUOTE_CHARS else f"{text[:QUOTE_CHARS]}... ({len(text)} characters)"


def _nearest_existing(path: Path) -> Path:
    p = path
    while True:
        try:
            if p.exists() or p.is_symlink() or p == p.parent:
                return p
        except OSError:
            pass
        p = p.parent


def _limit(base: Path, name: str, default: int) -> int:
    try:
        return os.pathconf(base, name)
    except (OSError, ValueError):
        return default


def check_name_lengths(path: Path, flag: str, suffix: str = "") -> None:
    """Every part of `path` (the last with `suffix`) fits NAME_MAX and the whole PATH_MAX of
    the file system it would be on; InputError naming `flag` otherwise."""
    full = Path(os.path.abspath(path))
    base = _nearest_existing(full)
    name_max = _limit(base if base.is_dir() else base.parent, "PC_NAME_MAX", 255)
    path_max = _limit(base if base.is_dir() else base.parent, "PC_PATH_MAX", 4096)
    parts = full.parts[1:]
    for i, part in enumerate(parts):
        n = len(os.fsencode(part + (suffix if i == len(parts) - 1 else "")))
        if n > name_max:
            extra = f" with '{suffix}'" if suffix and i == len(parts) - 1 else ""
            raise InputError(f"{flag} {_clip(str(path))}: a name of {n} bytes{extra}; this file system takes "
                             f"at most {name_max}")
    total = len(os.fsencode(str(full) + suffix))
    if total >= path_max:
        raise InputError(f"{flag} {_clip(str(path))}: a path of {total} bytes; at most {path_max - 1}")


def check_writable_file(path: Path, flag: str) -> None:
    """`path` can be written as a file (`vshp node --report`): its folder exists and takes a new
    file, or the file exists and opens for writing. Writes nothing that stays."""
    path = Path(path)
    check_name_lengths(path, flag)
    try:
        if path.is_dir():
            raise InputError(f"{flag} {_clip(str(path))}: is a folder, not a file")
        parent = path.parent if str(path.parent) else Path(".")
        if not parent.is_dir():
            raise InputError(f"{flag} {_clip(str(path))}: the folder {_clip(str(parent))} does not exist")
        if path.exists():
            fd = os.open(path, os.O_WRONLY | os.O_APPEND)  # writes nothing, truncates nothing
            os.close(fd)
        else:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            os.close(fd)
            with contextlib.suppress(OSError):
                os.unlink(path)
    except OSError as err:
        raise InputError(f"{flag} {_clip(str(path))}: cannot be written: {err.strerror or err}") from None


def check_out_path(out: Path, flag: str = "--out") -> None:
    """The names a run writes for `out` (`out`, `<out>.partial`, `<out>.lock`) fit the file
    system, and the lock file is not a folder; the orchestrator's check_out does the rest."""
    for suffix in (".partial", ".lock"):
        check_name_lengths(out, flag, suffix)
    lock = Path(out).with_name(Path(out).name + ".lock")
    try:
        if lock.is_dir():
            raise InputError(f"{flag} {_clip(str(out))}: its lock file {_clip(str(lock))} is a folder; remove it")
    except OSError as err:
        raise InputError(f"{flag} {_clip(str(out))}: cannot be used: {err.strerror or err}") from None
