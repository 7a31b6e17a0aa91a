"""STATUSTEXT as ground stations expect it: filtered by the SM2P_VERBOSE parameter (`verbosity`, the
least severe severity sent), and texts longer than 50 characters split by the MAVLink 2 chunk rules
(one non-zero id, chunk_seq 0, 1, ...; the last chunk shorter than 50 characters, an empty one when
the text fills its last chunk exactly)."""
from __future__ import annotations

from typing import Any, Callable

from companion.mavlink.enums import MAV_SEVERITY_INFO

STATUSTEXT_CHUNK = 50
MAX_CHUNKS = 256


class StatusTexts:
    def __init__(self, mav: Any, send: Callable[[Any], Any]) -> None:
        self.mav = mav
        self.send = send                    # the link thread's own sending (`send_now`)
        self.verbosity = MAV_SEVERITY_INFO  # the least severe STATUSTEXT sent (SM2P_VERBOSE)
        self.text_id = 0                    # the id of the last chunked text (1..65535)

    def encode(self, severity: int, text: str) -> list:
        """The STATUSTEXT messages that say `text` (none when SM2P_VERBOSE filters it out)."""
        if severity > self.verbosity:
            return []
        data = text.encode("ascii", "replace")
        if len(data) <= STATUSTEXT_CHUNK:
            return [self.mav.statustext_encode(severity, data, 0, 0)]
        self.text_id = self.text_id % 0xFFFF + 1
        chunks = [data[i:i + STATUSTEXT_CHUNK] for i in range(0, len(data), STATUSTEXT_CHUNK)]
        if len(chunks[-1]) == STATUSTEXT_CHUNK:
            chunks.append(b"")          # the receiver knows the text ended by a chunk shorter than 50
        return [self.mav.statustext_encode(severity, c, self.text_id, k) for k, c in enumerate(chunks[:MAX_CHUNKS])]

    def send_now(self, severity: int, text: str) -> None:
        """From the link thread itself: encode and send at once."""
        for msg in self.encode(severity, text):
            self.send(msg)
