"""A full disk is a clear error and keeps what fits (issue 17 item 4).

- `atomic_write_text`: a file is written to a temporary name beside it and renamed over the
  target, so a reader sees the whole old file, the whole new one or none, never 0 bytes.
- `Reserve`: a few KiB taken in the run folder when the run starts and given back when it
  fails, so that failure.json and metrics.json still fit on a disk the run filled.
- `DiskFull` and `disk_full_message`: the one line, "no space left on DEVICE while writing
  FILE at t = T s".
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
from pathlib import Path

#: room kept for failure.json and metrics.json (each a few KiB) on a disk the run fills
RESERVE_BYTES = 256 << 10
#: a failed run whose disk has less than this free (the reserve given back aside) failed for
#: lack of space, whichever process hit it first (a dds recorder or node writes its own files)
FULL_BELOW_BYTES = 256 << 10
RESERVE_NAME = ".vshp-reserve"


def is_enospc(err: BaseException) -> bool:
    return isinstance(err, OSError) and err.errno in (errno.ENOSPC, errno.EDQUOT)


class DiskFull(OSError):
    """No space left while writing `filename`, at simulated time `t_s` (None: unknown)."""

    def __init__(self, filename: Path | str, t_s: float | None = None):
        super().__init__(errno.ENOSPC, os.strerror(errno.ENOSPC), str(filename))
        self.t_s = t_s


def device_of(path: Path | str) -> str:
    """The device and mount point holding `path`, as /proc/mounts names them."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    best, dev = "", str(p)
    with contextlib.suppress(OSError), open("/proc/mounts") as f:
        for line in f:
            parts = line.split()
            if len(parts) < 2:
                continue
            mnt = parts[1].replace("\\040", " ")
            if (str(p) == mnt or str(p).startswith(mnt.rstrip("/") + "/")) and len(mnt) > len(best):
                best, dev = mnt, f"{parts[0]} ({mnt})"
    return dev


def free_bytes(path: Path | str) -> int:
    """Bytes free for this user on the disk holding `path` (-1 if it cannot be told)."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return shutil.disk_usage(p).free
    except OSError:
        return -1


def disk_full_message(filename: Path | str, t_s: float | None) -> str:
    when = f"t = {t_s:.3f} s" if t_s is not None else "t = ? (before the first tick was written)"
    return f"no space left on {device_of(filename)} while writing {filename} at {when}"


def atomic_write_text(path: Path, text: str) -> None:
    """`text` into `path` through a temporary file renamed over it (also on a full disk: then
    the old file, or none, stays and the OSError is raised)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


class Reserve:
    """RESERVE_BYTES held in `folder/.vshp-reserve` until `release()` (or the folder goes)."""

    def __init__(self, folder: Path, nbytes: int = RESERVE_BYTES):
        self.path = folder / RESERVE_NAME
        try:
            with open(self.path, "wb") as f:
                try:
                    os.posix_fallocate(f.fileno(), 0, nbytes)
                except (AttributeError, OSError):
                    f.write(b"\0" * nbytes)  # where fallocate is not supported
        except OSError as err:
            with contextlib.suppress(OSError):
                self.path.unlink()
            if is_enospc(err):
                raise DiskFull(self.path) from None
            raise

    def release(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
