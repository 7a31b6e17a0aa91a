"""MAVLink routing between a participant's ports (the SITL's, the companion's), as an autopilot routes between its links.

Rules (MAVLink developer guide, "Routing"): every port has its own parser; the router learns on which
port each (system, component) speaks. A received message is
- handed to the local component when it is broadcast (no target, or target_system 0) or addressed to
  our system with target_component 0 or ours;
- forwarded, raw (signature and sequence untouched), to every other port when broadcast, or to the
  ports where its target system (and component, unless 0) has been heard when targeted elsewhere;
  never back to the port it came from. Messages of ids outside the dialect are forwarded as broadcast.
Frames that do not parse (garbage, a bad CRC, a truncated packet) are dropped and counted. Our own
messages are routed the same way. Every valid packet received and every packet we send is written
once to the tlog.
"""
from __future__ import annotations

import select
import time

from companion.mavlink.links import Port, TcpServer
from companion.mavlink.signing import check_incoming, is_signature_refusal, protected_ids, sign_outgoing

_MAVLINK1_HEADER_AND_CRC = 6 + 2


class Router:
    def __init__(self, mav_module, system: int, component: int, tlog=None, signing_key: bytes | None = None):
        self.mod = mav_module
        self.mav = mav_module.MAVLink(None, srcSystem=system, srcComponent=component, use_native=False)
        # With a key: everything we send is signed; protected traffic received must be (signing.py).
        self.signing_key = signing_key
        self._protected = protected_ids(mav_module) if signing_key is not None else frozenset()
        if signing_key is not None:
            sign_outgoing(self.mav, signing_key)
        self.system = system
        self.component = component
        self.tlog = tlog
        self.ports: list[Port] = []
        self.servers: list[TcpServer] = []
        self._parsers: dict[int, object] = {}
        self.routes: dict[tuple[int, int], set[int]] = {}
        self.stats = {"rx_packets": 0, "rx_bad": 0, "rx_signature_refused": 0, "tx_packets": 0, "forwarded": 0,
                      "ports_dropped": 0}
        self.refused_types: set[str] = set()     # names of the messages refused for their signature

    # -- ports ---------------------------------------------------------------------------------
    def add(self, endpoint) -> None:
        if isinstance(endpoint, TcpServer):
            self.servers.append(endpoint)
        else:
            self._add_port(endpoint)

    def _add_port(self, port: Port) -> None:
        parser = self.mod.MAVLink(None, use_native=False)
        parser.robust_parsing = True
        if self.signing_key is not None:
            check_incoming(parser, self.signing_key, self._protected)
        self.ports.append(port)
        self._parsers[id(port)] = parser

    def _remove_closed(self) -> None:
        dead = [p for p in self.ports if p.closed]
        for p in dead:
            self.ports.remove(p)
            self._parsers.pop(id(p), None)
            for holders in self.routes.values():
                holders.discard(id(p))
            self.stats["ports_dropped"] += 1

    def port_errors(self) -> dict:
        """Failed reads and sends per open port ({name: {"recv": n, "send": m}}, ports with any only)."""
        out = {}
        for p in self.ports:
            recv, send = int(getattr(p, "recv_errors", 0)), int(getattr(p, "errors", 0))
            if recv or send:
                out[p.name] = {"recv": recv, "send": send}
        return out

    def close(self) -> None:
        self.flush()
        for p in self.ports:
            p.close()
        for s in self.servers:
            s.close()

    # -- sending -------------------------------------------------------------------------------
    def _targets(self, msg) -> tuple[int, int]:
        ts = getattr(msg, "target_system", None)
        if ts is None or not isinstance(ts, int):
            return 0, 0
        tc = getattr(msg, "target_component", 0)
        return ts, tc if isinstance(tc, int) else 0

    def _destinations(self, target: tuple[int, int], exclude: int | None) -> list[Port]:
        ts, tc = target
        if ts == 0:
            return [p for p in self.ports if id(p) != exclude]
        wanted: set[int] = set()
        for (sysid, compid), holders in self.routes.items():
            if sysid == ts and (tc == 0 or compid == tc):
                wanted |= holders
        return [p for p in self.ports if id(p) in wanted and id(p) != exclude]

    def send(self, msg) -> bytes:
        """Encode one of our own messages (next sequence number) and route it."""
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.stats["tx_packets"] += 1
        target = self._targets(msg)
        ports = self._destinations(target, None)
        if not ports and target[0] != 0:
            ports = self.ports  # never heard the target yet: a router would drop it; we offer it everywhere
        for p in ports:
            p.flush()       # keep the order of what was queued before
            p.send(buf)
        if self.tlog is not None:
            self.tlog.write(buf)
        return buf

    def next_seq(self) -> int:
        seq = self.mav.seq
        self.mav.seq = (seq + 1) % 256
        return seq

    def send_broadcast_frame(self, buf: bytes) -> None:
        """A frame packed elsewhere with `next_seq()` (telemetry), queued to every port until flush()."""
        self.stats["tx_packets"] += 1
        for p in self.ports:
            p.queue(buf)
        if self.tlog is not None:
            self.tlog.write(buf)

    def send_broadcast_frames(self, frames: list[bytes]) -> None:
        """Frames of one instant (packed with `next_seq()`), to every port, in one go."""
        self.stats["tx_packets"] += len(frames)
        for p in self.ports:
            for buf in frames:
                p.queue(buf)
            p.flush()
        if self.tlog is not None:
            self.tlog.write_many(frames)

    def flush(self) -> None:
        for p in self.ports:
            p.flush()

    # -- receiving -----------------------------------------------------------------------------
    def poll(self, timeout: float = 0.0) -> list:
        """Wait up to `timeout` s for input; route it; return the messages for the local component."""
        self.flush()
        if any(p.pending() for p in self.ports):
            timeout = 0.0
        fds = [p for p in self.ports if p.fileno() is not None] + self.servers
        if fds:
            try:
                readable, _, _ = select.select(fds, [], [], max(timeout, 0.0))
            except (OSError, ValueError):  # a port closed under us: drop it next time
                readable = fds
        else:
            if timeout > 0:
                time.sleep(timeout)
            readable = []
        for srv in self.servers:
            if srv in readable:
                for port in srv.accept():
                    self._add_port(port)
        local = []
        for port in list(self.ports):
            if port in readable or port.pending():
                for data in port.recv_chunks():
                    local.extend(self._ingest(port, data))
        self._remove_closed()
        return local

    def _ingest(self, port: Port, data: bytes) -> list:
        parser = self._parsers[id(port)]
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # robust parsing should not raise; a parser bug must not kill the SITL
            self.stats["rx_bad"] += 1
            _reset_parser(parser)
            return []
        if port.frames_end_with_chunk and parser.buf_len() > 0:
            # A datagram ended inside a frame: that frame is lost, and it must not eat the next one.
            self.stats["rx_bad"] += 1
            _reset_parser(parser)
        local = []
        pid = id(port)
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                refused = is_signature_refusal(msg)
                self.stats["rx_signature_refused" if refused else "rx_bad"] += 1
                if refused:
                    self.refused_types.add(self._name_of(msg))
                continue
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            if src == (self.system, self.component):
                continue  # our own packet looped back
            self.stats["rx_packets"] += 1
            raw = msg.get_msgbuf()
            if self.tlog is not None:
                self.tlog.write(raw)
            self.routes.setdefault(src, set()).add(pid)
            target = self._targets(msg)
            if target != (self.system, self.component):
                for p in self._destinations(target, pid):
                    p.send(raw)
                    self.stats["forwarded"] += 1
            ts, tc = target
            if ts == 0 or (ts == self.system and tc in (0, self.component)):
                local.append(msg)
        return local

    def _name_of(self, bad_data) -> str:
        """The message name of a refused MAVLink 2 frame (its id from the header)."""
        data = bytes(getattr(bad_data, "data", b"") or b"")
        if len(data) >= 10 and data[0] == 0xFD:
            cls = self.mod.mavlink_map.get(data[7] | data[8] << 8 | data[9] << 16)
            if cls is not None:
                return cls.msgname
        return "message"

    def seen(self, system: int, component: int) -> bool:
        return bool(self.routes.get((system, component)))


def _reset_parser(parser) -> None:
    """Forget a partly received frame (pymavlink keeps it in buf from buf_index on)."""
    parser.buf, parser.buf_index = bytearray(), 0
    parser.expected_length = _MAVLINK1_HEADER_AND_CRC  # what pymavlink expects before any header
