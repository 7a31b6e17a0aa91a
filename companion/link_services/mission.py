"""The mission, fence and rally uploads (companion/mission_inbox.py) and the cloud ceiling. Without
the world (the map is still loading) there is no inbox and the mission protocol waits: the
uploader's retries find the inbox once `set_world` has made it; the last 10 cloud ceilings heard
before are applied to it then."""
from __future__ import annotations

from typing import Any, Callable

from companion.mission_inbox import MissionInbox

EARLY_CEILINGS_KEPT = 10


class MissionDesk:
    def __init__(self, mav: Any, send: Callable[[Any], Any], log: Callable[[str, dict], None]) -> None:
        self.mav = mav
        self.send = send
        self.log = log
        self.inbox: MissionInbox | None = None
        self.early_ceilings: list = []    # SM2P_CLOUD_CEILING heard before the inbox existed

    def set_world(self, world, timing) -> None:
        """The mission map is loaded: uploads can be validated from now on."""
        inbox = MissionInbox(self.mav, self.send, world, timing, log=self.log)
        early, self.early_ceilings = self.early_ceilings, []
        for msg in early:
            inbox.on_ceiling(msg)
        self.inbox = inbox

    def on_ceiling(self, msg) -> None:
        if self.inbox is None:
            self.early_ceilings = self.early_ceilings[-(EARLY_CEILINGS_KEPT - 1):] + [msg]   # applied once the map is in
        else:
            self.inbox.on_ceiling(msg)

    def handle(self, msg) -> bool:
        """A message of the mission protocol, answered (False: not one, or no inbox yet)."""
        return self.inbox is not None and self.inbox.handle(msg)

    def poll(self) -> None:
        if self.inbox is not None:
            self.inbox.poll()
