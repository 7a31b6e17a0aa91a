"""DIR/runs.jsonl: one JSON line per finished run, and DIR/campaign.json: the folder's configuration.

Loss-free and resumable:
- one writer: the campaign process holds an exclusive `flock` on DIR/.lock (released by the kernel
  however the process ends, kill -9 included); a second campaign on the same folder is refused;
- each record is one `write(2)` of a whole line on an O_APPEND descriptor followed by `fsync`, so a
  killed process leaves every line it wrote whole, and a finished run is on disk before the next
  result is taken;
- on opening, a last line without its newline (only a crash of the machine mid-write can leave one)
  is cut off with a warning, and a key already present is never appended again (the first one stays):
  a restart redoes no finished run and doubles none.
"""
from __future__ import annotations

import fcntl
import json
import os
import sys
from pathlib import Path

from companion.campaign.config import SCHEMA, Settings
from scenarios.atomic import atomic_write
from scenarios.errors import UserError

RUNS = "runs.jsonl"
CONFIG = "campaign.json"
LOCK = ".lock"


def write_atomic(path: Path, text: str) -> None:
    """The whole file or the old one: a temporary file beside it, then rename."""
    with atomic_write(path, "w", sync=True) as fh:
        fh.write(text)


def read_runs(path: Path, repair: bool = False) -> list[dict]:
    """The records of a runs.jsonl, first record of each key; a torn last line is dropped (and cut
    from the file when `repair`); any other line that is not a record is a UserError naming it."""
    if not path.exists():
        return []
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if end < len(data):
        print(f"sm2p campaign: {path}: dropped a torn last line ({len(data) - end} bytes, no newline)",
              file=sys.stderr)
        if repair:
            with open(path, "r+b") as fh:
                fh.truncate(end)
                fh.flush()
                os.fsync(fh.fileno())
    records, seen = [], set()
    for n, line in enumerate(data[:end].splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except ValueError:
            raise UserError(f"{path}:{n}: not a JSON run record") from None
        if not isinstance(rec, dict) or "key" not in rec:
            raise UserError(f"{path}:{n}: not a run record (no key)")
        if rec["key"] in seen:
            continue
        seen.add(rec["key"])
        records.append(rec)
    return records


class RunStore:
    """The campaign folder, opened for writing by one campaign at a time."""

    def __init__(self, out_dir: Path, settings: Settings) -> None:
        self.dir = Path(out_dir)
        self.path = self.dir / RUNS
        self._lock_fd = os.open(self.dir / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._lock_fd)
            raise UserError(f"--out {self.dir}: another campaign is writing to this folder") from None
        try:
            self._bind(settings)
            self.records = read_runs(self.path, repair=True)
        except BaseException:
            self.close()
            raise
        self.done = {r["key"] for r in self.records}
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def _bind(self, settings: Settings) -> None:
        cfg = self.dir / CONFIG
        if cfg.exists():
            try:
                there = json.loads(cfg.read_text(encoding="utf-8"))
                stored = there["settings"]
            except (OSError, ValueError, KeyError, TypeError):
                raise UserError(f"--out {self.dir}: {cfg.name} is not a campaign configuration") from None
            diff = settings.differences(stored)
            if diff:
                raise UserError(f"--out {self.dir}: holds a campaign of another configuration ({'; '.join(diff)}); "
                                f"use another --out")
        else:
            if (self.dir / RUNS).exists():
                raise UserError(f"--out {self.dir}: has a {RUNS} but no {CONFIG}; use another --out")
            write_atomic(cfg, json.dumps({"schema": SCHEMA, "settings": settings.to_dict()}, indent=1) + "\n")

    def append(self, record: dict) -> bool:
        """Write one finished run; False (nothing written) when its key is on disk already."""
        key = record["key"]
        if key in self.done:
            return False
        line = (json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n").encode("utf-8")
        view = memoryview(line)
        while view:                        # one write(2) for a regular file; the loop only guards a short write
            n = os.write(self._fd, view)
            view = view[n:]
        os.fsync(self._fd)
        self.done.add(key)
        self.records.append(record)
        return True

    def close(self) -> None:
        for name in ("_fd", "_lock_fd"):
            fd = getattr(self, name, None)
            if fd is not None:
                os.close(fd)
                setattr(self, name, None)

    def __enter__(self) -> "RunStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
