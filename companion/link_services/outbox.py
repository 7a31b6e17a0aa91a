"""What the decision loop posts (advice, STATUSTEXT): queued from any thread, the link thread woken
at once by a wake port, and sent by the link thread -- or counted as dropped while no system id is
latched to send it as."""
from __future__ import annotations

import queue
import socket
from typing import Any, Callable

from companion.mavlink.links import Port


class WakePort(Port):
    """A port that carries no MAVLink: poking it wakes the link thread's select at once, so advice the
    decision loop posts leaves now instead of at the end of the current 50 ms wait."""

    name = "wake"

    def __init__(self) -> None:
        self._rx, self._tx = socket.socketpair()
        self._rx.setblocking(False)
        self._tx.setblocking(False)

    def fileno(self) -> int:
        return self._rx.fileno()

    def poke(self) -> None:
        try:
            self._tx.send(b"\0")
        except (BlockingIOError, OSError):
            return  # already poked (the buffer is full) or closing: either way the thread wakes

    def recv_chunks(self) -> list[bytes]:
        """Empty the wake-up bytes (until the socket would block); they carry nothing."""
        try:
            while self._rx.recv(4096):
                continue
        except (BlockingIOError, OSError):
            return []
        return []

    def send(self, data: bytes) -> None:
        return None

    def close(self) -> None:
        self.closed = True
        self._rx.close()
        self._tx.close()


class Outbox:
    """The queue between the decision loop and the link thread; counts "posted" and
    "dropped_before_latch" in the link's `stats`."""

    def __init__(self, stats: dict) -> None:
        self.stats = stats
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        self.wake = WakePort()          # the link adds it to its router: a post wakes the select

    def put(self, msg) -> None:
        """From any thread: queue the message and wake the link thread."""
        self.queue.put(msg)
        self.wake.poke()

    def drain(self, send: Callable[[Any], Any], latched: Callable[[], bool]) -> None:
        """Send everything queued (the link thread): dropped, and counted, while `latched()` is false."""
        while True:
            try:
                msg = self.queue.get_nowait()
            except queue.Empty:
                return
            if latched():
                send(msg)
                self.stats["posted"] += 1
            else:
                self.stats["dropped_before_latch"] += 1
