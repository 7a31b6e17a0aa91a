"""A flood of MAVLink messages at a companion's port, from a process of its own (so the flood's cost is
not the measuring process's): `python -m companion.flood --port P [--rate 10000] [--seconds 10]`.

The frames are ATTITUDE of system `--system`, component 1 -- telemetry of the vehicle itself, so every
one passes the companion's router, its filters and its incoming queue, the worst case for its link
thread -- packed once (MAVLink 2, common.xml, sequence numbers cycling) and sent 35 to a datagram,
paced every 10 ms. It prints one JSON line: frames sent and the wall times (time.time()) of the first
and the last datagram, which is the flood's window for whoever measures it.
"""
from __future__ import annotations

import argparse
import json
import socket
import sys
import time

FRAMES_PER_DATAGRAM = 35       # 40-byte ATTITUDE frames: 1,400 bytes, as UDP telemetry batches go
TICK_S = 0.01


def frames(system: int, count: int = 256) -> list[bytes]:
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=system, srcComponent=1)
    out = []
    for k in range(count):
        mav.seq = k % 256
        out.append(bytes(mav.attitude_encode(k * 10, 0.0, 0.0, 0.1 * (k % 60), 0.0, 0.0, 0.0).pack(mav)))
    return out


def flood(host: str, port: int, rate: float, seconds: float, system: int) -> dict:
    pool = frames(system)
    datagrams = [b"".join(pool[(i + j) % len(pool)] for j in range(FRAMES_PER_DATAGRAM))
                 for i in range(0, len(pool), FRAMES_PER_DATAGRAM)]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    sent = dropped = k = 0
    t_first = time.time()
    t0 = time.monotonic()
    while (elapsed := time.monotonic() - t0) < seconds:
        due = int(min(elapsed + TICK_S, seconds) * rate)
        while sent + dropped < due:
            try:
                sock.sendto(datagrams[k % len(datagrams)], (host, port))
                sent += FRAMES_PER_DATAGRAM
            except (BlockingIOError, OSError):
                dropped += FRAMES_PER_DATAGRAM      # the local socket buffer was full
            k += 1
        time.sleep(max(0.0, TICK_S - (time.monotonic() - t0 - elapsed)))
    t_last = time.time()
    sock.close()
    return {"frames_sent": sent, "frames_not_sent": dropped, "t_first": t_first, "t_last": t_last,
            "rate_achieved": round(sent / max(t_last - t_first, 1e-9), 1)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m companion.flood")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--rate", type=float, default=10_000.0, help="messages per second")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--system", type=int, default=1, help="the system id the frames claim")
    a = p.parse_args(argv)
    print(json.dumps(flood(a.host, a.port, a.rate, a.seconds, a.system)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
