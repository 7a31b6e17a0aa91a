"""Writing a file so that a reader never sees half of it: a temporary file beside the target, moved
into place by one rename once it is complete (POSIX rename is atomic on one file system). Every
file the project writes for others to read (cache entries, outcomes, campaign records, pictures,
pages) goes through here; the MAVLink layer's generated dialect keeps its own copy, as that layer
imports nothing of ours."""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterator


def umask() -> int:
    """The process's umask (read by setting it, so set back at once)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def ordinary_file_mode() -> int:
    """The mode `open` would give a new file (mkstemp's own is 0600)."""
    return 0o666 & ~umask()


@contextmanager
def atomic_write(path: Path, mode: str = "w", *, sync: bool = False, permissions: int | None = None,
                 make_parents: bool = False) -> Iterator[IO]:
    """A file object to write `path` through. On a clean exit the file is closed (flushed and fsynced
    first with `sync`, for a file that must survive the machine going down), given `permissions`
    (None: mkstemp's 0600) and renamed onto `path`; on any error it is removed and `path` is untouched.
    `mode` is "w" (text, UTF-8) or "wb"."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write: mode must be 'w' or 'wb', not {mode!r}")
    path = Path(path)
    if make_parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if mode == "w" else {})) as fh:
            yield fh
            if sync:
                fh.flush()
                os.fsync(fh.fileno())
        if permissions is not None:
            os.chmod(tmp, permissions)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
