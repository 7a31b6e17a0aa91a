"""Byte-exact MAVLink 2 packing of one message type without building a pymavlink message object.

pymavlink's `<name>_encode(...)` + `pack()` costs ~25 us per message (an object, a header object,
two CRC objects); a SITL streaming its telemetry at 2,000 simulated steps per second cannot afford
that. `FastPacker` does the same work with one precompiled struct: payload in wire order, MAVLink 2
trailing-zero truncation, header, CRC-16/MCRF4XX with the message's CRC_EXTRA; no array fields. With
a `signer` (the pymavlink MAVLink object whose signing is set up, signing.py) frames are signed with
its key and timestamp counter. tests/test_dialect.py checks the bytes equal pymavlink's for every type
it packs, signed and unsigned.
"""
from __future__ import annotations

import operator
import struct

from companion.mavlink.signing import sign_frame

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


class FastPacker:
    def __init__(self, mav_module, message_class, system: int, component: int, signer=None):
        if any(message_class.array_lengths):
            raise ValueError(f"{message_class.msgname}: array fields are not supported by FastPacker")
        self.msg_id = message_class.id
        self.name = message_class.msgname
        self._payload = message_class.unpacker
        order = [message_class.fieldnames.index(f) for f in message_class.ordered_fieldnames]
        self._reorder = None if order == list(range(len(order))) else operator.itemgetter(*order)
        self._crc_extra = bytes([message_class.crc_extra])
        self._system = system
        self._component = component
        self._signer = signer
        crc = getattr(mav_module, "mcrf4xx", None)
        if crc is None:  # no C CRC available: pymavlink's own (slow) one
            def crc(buf, init, _x=mav_module.x25crc):
                c = _x()
                c.crc = init
                c.accumulate(buf)
                return c.crc
        self._crc = crc

    def pack(self, seq: int, *fields) -> bytes:
        """The frame for `fields` given in the XML (encode-function) order."""
        payload = self._payload.pack(*(fields if self._reorder is None else self._reorder(fields)))
        payload = payload.rstrip(b"\x00") or payload[:1]   # MAVLink 2 truncation, at least one byte
        signer = self._signer
        signed = signer is not None and signer.signing.sign_outgoing
        header = _HEADER.pack(253, len(payload), 1 if signed else 0, 0, seq, self._system, self._component,
                              self.msg_id & 0xFFFF, self.msg_id >> 16)
        body = header + payload
        frame = body + _CRC.pack(self._crc(body[1:] + self._crc_extra, 0xFFFF))
        return sign_frame(signer, frame) if signed else frame
