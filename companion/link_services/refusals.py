"""A STATUSTEXT WARNING when the router refused unsigned or badly signed traffic (a signing key set):
how many since the last warning, of which message types, at most every 10 s."""
from __future__ import annotations

from typing import Callable

from companion.mavlink.enums import MAV_SEVERITY_WARNING

WARN_EVERY_S = 10.0


class RefusalWarnings:
    """Reads the router's "rx_signature_refused" count and `refused_types`; `statustext(severity,
    text)` sends from the link thread; `log(event, data)` records each warning."""

    def __init__(self, router, statustext: Callable[[int, str], None], log: Callable[[str, dict], None]) -> None:
        self.router = router
        self.statustext = statustext
        self.log = log
        self.warned = 0                   # the refusals counted by the last warning
        self.next_warning = 0.0

    def poll(self, now: float) -> None:
        refused = self.router.stats.get("rx_signature_refused", 0)
        if refused <= self.warned or now < self.next_warning:
            return
        names = ", ".join(sorted(self.router.refused_types)) or "messages"
        self.statustext(MAV_SEVERITY_WARNING, f"SM2P: refused {refused - self.warned} unsigned or badly "
                                              f"signed {names} ({refused} so far)")
        self.log("signature_refused", {"count": refused, "types": sorted(self.router.refused_types)})
        self.warned = refused
        self.next_warning = now + WARN_EVERY_S
