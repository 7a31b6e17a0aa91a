"""MAVLink 2 message signing for every SM2P link (SPEC section 7, optional).

With a key, everything a participant sends is signed (pymavlink's signing for encoded messages,
`sign_frame` for the frames FastPacker packs), and what it receives is checked: mission, fence and
rally traffic (the MISSION_* messages), commands (COMMAND_LONG / COMMAND_INT) and the project's
SM2P_ADVICE / SM2P_CLOUD_CEILING are accepted only when signed with the key; unsigned or badly signed
ones are refused before they reach anything and counted (the router's `rx_signature_refused`).
Telemetry and heartbeats are accepted unsigned too, so a ground station without the key can still
watch the flight.

The key: 64 hex digits (the 32-byte secret), or any other text as a passphrase hashed with SHA-256
(the convention of MAVProxy's `signing setup PASSPHRASE`), or `@FILE` to read either from a file.
Timestamps are the standard 10 microsecond units since 2015-01-01 UTC, starting from the wall clock.
"""
from __future__ import annotations

import hashlib
import os
import struct
import time
from pathlib import Path

from companion.mavlink.errors import InputError

SIGNING_EPOCH_UNIX = 1420070400
SIGNING_ENV = "SM2P_SIGNING_KEY"
PROTECTED_NAMES = frozenset({
    "MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_REQUEST", "MISSION_REQUEST_INT",
    "MISSION_REQUEST_LIST", "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "MISSION_WRITE_PARTIAL_LIST",
    "COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "SM2P_ADVICE", "SM2P_CLOUD_CEILING"})


def load_key(text: str, flag: str = "--signing-key") -> bytes:
    """The 32-byte secret of a key text (see the module docstring); InputError naming `flag` if unusable."""
    if text.startswith("@"):
        path = Path(text[1:])
        try:
            text = path.read_text(encoding="utf-8").strip()
        except OSError as exc:
            raise InputError(f"{flag} {path}: cannot read ({exc.strerror})") from None
        except UnicodeDecodeError:
            raise InputError(f"{flag} {path}: not a text file") from None
    if not text:
        raise InputError(f"{flag}: the key is empty")
    if len(text) == 64 and all(c in "0123456789abcdefABCDEF" for c in text):
        return bytes.fromhex(text)
    return hashlib.sha256(text.encode("utf-8")).digest()   # a passphrase


def protected_ids(mav_module) -> frozenset[int]:
    return frozenset(mid for mid, cls in mav_module.mavlink_map.items() if cls.msgname in PROTECTED_NAMES)


def now_timestamp() -> int:
    return int((time.time() - SIGNING_EPOCH_UNIX) * 100_000)


def sign_outgoing(mav, key: bytes, link_id: int = 0) -> None:
    """Make a pymavlink MAVLink object sign everything it packs."""
    mav.signing.secret_key = key
    mav.signing.link_id = link_id
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = max(mav.signing.timestamp, now_timestamp())


def check_incoming(parser, key: bytes, protected: frozenset[int]) -> None:
    """Make a parser refuse unsigned or badly signed messages of the protected ids."""
    parser.signing.secret_key = key
    parser.signing.allow_unsigned_callback = lambda mav, msg_id: msg_id not in protected


def is_signature_refusal(bad_data) -> bool:
    return "signature" in str(getattr(bad_data, "reason", "")).lower()


_LINK_TS = struct.Struct("<BQ")


def sign_frame(mav, frame: bytes) -> bytes:
    """Sign a MAVLink 2 frame packed with the signed flag set (FastPacker): append link id,
    timestamp and the 6-byte SHA-256 signature, with `mav`'s key and timestamp counter."""
    s = mav.signing
    body = frame + _LINK_TS.pack(s.link_id, s.timestamp)[:7]
    s.timestamp += 1
    return body + hashlib.sha256(s.secret_key + body).digest()[:6]


def add_signing_argument(parser) -> None:
    parser.add_argument("--signing-key", default=None, metavar="KEY",
                        help="MAVLink 2 signing on every link: 64 hex digits, a passphrase (SHA-256, as MAVProxy's "
                             "`signing setup`) or @FILE; default $SM2P_SIGNING_KEY, else no signing. Unsigned or "
                             "badly signed mission, fence, command and advice traffic is then refused and counted")


def key_from_args(args) -> bytes | None:
    """The key of --signing-key, else of $SM2P_SIGNING_KEY, else None (no signing)."""
    given = getattr(args, "signing_key", None)
    text = given if given is not None else os.environ.get(SIGNING_ENV)
    flag = "--signing-key" if given is not None else f"${SIGNING_ENV}"
    return load_key(text, flag) if text else None
