"""MAVLink 2 signing (SPEC section 7): with a key, the SITL and the companion refuse unsigned or badly
signed commands, mission uploads and advice (counted, never applied) and still accept unsigned
telemetry and heartbeats; the key may be hex, a passphrase or @FILE."""
from __future__ import annotations

import hashlib
import time

import pytest

from companion_support import FakeAutopilot, running_companion
from companion.mavlink.errors import InputError
from companion.mavlink.mission_protocol import MISSION, PlanUploader, ProtocolTiming
from companion.mavlink.plan_items import victim_items
from companion.mavlink.signing import load_key, sign_outgoing
from test_sitl_support import Client, running_sitl, world

KEY = bytes(range(32))
SET_INTERVAL, ATTITUDE = 511, 30


def test_key_forms(tmp_path):
    assert load_key(KEY.hex()) == KEY
    assert load_key("correct horse") == hashlib.sha256(b"correct horse").digest()
    f = tmp_path / "k.txt"
    f.write_text(KEY.hex() + "\n")
    assert load_key(f"@{f}") == KEY
    with pytest.raises(InputError, match="--signing-key .*cannot read"):
        load_key(f"@{tmp_path / 'none'}")


def test_the_sitl_refuses_unsigned_and_badly_signed_commands(tmp_path):
    with running_sitl(tmp_path, speedup=10.0, mission_control="none", signing_key=KEY) as (run, port):
        c = Client(port)
        try:
            c.wait("GLOBAL_POSITION_INT")              # unsigned heartbeats and telemetry still flow
            c.command(SET_INTERVAL, ATTITUDE, -1)       # unsigned: refused
            time.sleep(0.5)
            assert not [m for m in _drain(c) if m.get_type() == "COMMAND_ACK"]
            sign_outgoing(c.mav, bytes(32))             # signed with another key: refused
            c.command(SET_INTERVAL, ATTITUDE, -1)
            time.sleep(0.5)
            assert not [m for m in _drain(c) if m.get_type() == "COMMAND_ACK"]
            assert run.sitl.router.stats["rx_signature_refused"] >= 2
            sign_outgoing(c.mav, KEY)                   # the right key: obeyed
            c.command(SET_INTERVAL, ATTITUDE, -1)
            assert c.ack_for(SET_INTERVAL).result == 0
        finally:
            c.close()


def _drain(client, seconds: float = 0.3) -> list:
    out, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        m = client.recv(0.05)
        if m is not None:
            out.append(m)
    return out


def test_the_companion_refuses_an_unsigned_mission_upload(tmp_path):
    w = world("1")
    v = w.victims[0]
    items = victim_items([(v.lat, v.lon, v.elevation)])
    with running_companion(tmp_path, w, signing_key=KEY) as (session, port):
        ap = FakeAutopilot(port, w)
        try:
            hb = ap.wait("HEARTBEAT", where=lambda m: m.get_srcComponent() == 191)
            assert hb.get_msgbuf()[2] & 1                # the companion signs what it sends
            up = PlanUploader(ap.mav, ap.mav.send, 7, 191, MISSION, items,
                              timing=ProtocolTiming(timeout_s=0.3, retries=2))
            up.start()
            deadline = time.monotonic() + 5.0
            while not up.finished and time.monotonic() < deadline:
                for m in ap.pump(0.05):
                    up.handle(m)
                up.poll()
            assert up.state == "failed"                  # never answered: the MISSION_COUNT was refused
            assert session.link.router.stats["rx_signature_refused"] >= 1
            assert session.link.inbox.receiver.stats["uploads_accepted"] == 0
            sign_outgoing(ap.mav, KEY)                   # signed, the same upload goes through
            assert ap.upload(MISSION, items).result == 0
        finally:
            ap.close()
