"""MAVLink byte transports of the SITL, opened from pymavlink-style URLs, several at once.

    udpout:HOST:PORT   send to HOST:PORT, and read the replies (a ground station listening there)
    udpin:HOST:PORT    listen on HOST:PORT (udp:... is the same); replies go to every peer heard
    tcpin:HOST:PORT    TCP server; every client connection is its own port
    tcp:HOST:PORT      TCP client (reconnects every second while the peer is away)
    anything else      handed to pymavlink's mavutil (serial devices: /dev/ttyUSB0,57600)

"udpin://0.0.0.0:14550"-style spellings (MAVSDK's) are accepted too. Port 0 binds an ephemeral port
(`bound_address` tells which). Every port is non-blocking; a write that cannot be delivered is
counted, never raised, so one dead peer cannot stop the aircraft.
"""
from __future__ import annotations

import errno
import re
import socket
import time
from collections import deque

from companion.mavlink.errors import InputError

_URL = re.compile(r"^(udpin|udpout|udp|tcpin|tcp)(?:://|:)([^:/]*):(\d+)$")
TCP_BACKLOG_LIMIT = 4 << 20   # bytes queued for a slow TCP client before it is dropped
MAX_UDP_PEERS = 16
UDP_BATCH_BYTES = 1400        # telemetry packets of one instant share a datagram up to this size


def _listening_socket(kind: int, host: str, port: int, name: str) -> socket.socket:
    """A non-blocking socket bound to (host, port) (all interfaces when host is empty); InputError if not."""
    sock = socket.socket(socket.AF_INET, kind)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host or "0.0.0.0", port))
    except OSError as exc:
        sock.close()
        raise InputError(f"--endpoint {name}: cannot bind ({exc.strerror})") from None
    sock.setblocking(False)
    return sock


class Port:
    """One MAVLink byte stream (its own parser in the router)."""

    name = "port"
    closed = False
    frames_end_with_chunk = False   # a byte stream: a frame may continue in the next read
    errors = 0                      # failed sends (counted by the ports that can fail)
    recv_errors = 0                 # failed reads: counted, never silent (Router.port_errors)

    def fileno(self) -> int | None:
        return None

    def recv(self) -> bytes:
        return b""

    def recv_chunks(self) -> list[bytes]:
        """What arrived, as the units the parser must see: one byte run for a stream."""
        data = self.recv()
        return [data] if data else []

    def send(self, data: bytes) -> None:
        raise NotImplementedError

    def queue(self, data: bytes) -> None:
        """Send soon: datagram ports gather the packets of one instant until flush()."""
        self.send(data)

    def flush(self) -> None:
        return None

    def pending(self) -> bool:
        """Data waiting that select() cannot see (in-process pipes)."""
        return False

    def close(self) -> None:
        self.closed = True


class _Batching:
    """Several MAVLink packets per UDP datagram, as autopilots send them; a parser reads them all.

    A MAVLink frame never spans two datagrams, so each datagram is parsed on its own
    (`frames_end_with_chunk`): a truncated frame or noise cannot swallow the next datagram's frames.
    """

    frames_end_with_chunk = True

    def recv(self) -> bytes:
        return b"".join(self.recv_chunks())

    def _init_batch(self) -> None:
        self._batch: list[bytes] = []
        self._batch_len = 0

    def queue(self, data: bytes) -> None:
        if self._batch_len + len(data) > UDP_BATCH_BYTES:
            self.flush()
        self._batch.append(data)
        self._batch_len += len(data)

    def flush(self) -> None:
        if self._batch:
            data = b"".join(self._batch)
            self._batch.clear()
            self._batch_len = 0
            self.send(data)


class UdpOutPort(_Batching, Port):
    def __init__(self, host: str, port: int):
        self.name = f"udpout:{host}:{port}"
        self.addr = (host or "127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.errors = 0
        self._init_batch()

    def fileno(self):
        return self.sock.fileno()

    def recv_chunks(self) -> list[bytes]:
        chunks = []
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable reported on a read: the peer is not up yet
                self.recv_errors += 1
                break
            chunks.append(data)
        return chunks

    def send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.addr)
        except OSError:
            self.errors += 1

    def close(self) -> None:
        self.closed = True
        self.sock.close()


class UdpInPort(_Batching, Port):
    def __init__(self, host: str, port: int):
        self.name = f"udpin:{host}:{port}"
        self.sock = _listening_socket(socket.SOCK_DGRAM, host, port, self.name)
        self.peers: dict[tuple, float] = {}
        self.errors = 0
        self._init_batch()

    @property
    def bound_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def fileno(self):
        return self.sock.fileno()

    def recv_chunks(self) -> list[bytes]:
        chunks = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.recv_errors += 1
                break
            if addr not in self.peers and len(self.peers) >= MAX_UDP_PEERS:
                oldest = min(self.peers, key=self.peers.get)
                del self.peers[oldest]
            self.peers[addr] = time.monotonic()
            chunks.append(data)
        return chunks

    def send(self, data: bytes) -> None:
        for addr in self.peers:
            try:
                self.sock.sendto(data, addr)
            except OSError:
                self.errors += 1

    def close(self) -> None:
        self.closed = True
        self.sock.close()


class _Buffered(Port):
    """A TCP stream with an outgoing queue (never blocks the simulation)."""

    def __init__(self, sock: socket.socket | None, name: str):
        self.sock = sock
        self.name = name
        self.out = bytearray()
        self.errors = 0

    def fileno(self):
        return self.sock.fileno() if self.sock is not None else None

    def _drop(self) -> None:
        if self.sock is not None:
            try:
                self.sock.close()
            except OSError:
                pass
        self.sock = None
        self.out.clear()

    def recv(self) -> bytes:
        if self.sock is None:
            return b""
        chunks = []
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.recv_errors += 1     # the connection is lost (the router counts the dropped port)
                data = b""
            if not data:
                self._lost()
                break
            chunks.append(data)
        self.flush()
        return b"".join(chunks)

    def _lost(self) -> None:
        self._drop()
        self.closed = True

    def send(self, data: bytes) -> None:
        if self.sock is None:
            return
        self.out += data
        if len(self.out) > TCP_BACKLOG_LIMIT:
            self.errors += 1
            self._lost()  # a client this slow would only fall further behind
            return
        self.flush()

    def flush(self) -> None:
        while self.out and self.sock is not None:
            try:
                n = self.sock.send(self.out)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._lost()
                return
            del self.out[:n]

    def close(self) -> None:
        self.closed = True
        self._drop()


class TcpStreamPort(_Buffered):
    """One client accepted by a TcpServer."""


class TcpClientPort(_Buffered):
    """Connects out; while the peer is away it retries every second (data sent meanwhile is lost)."""

    def __init__(self, host: str, port: int):
        super().__init__(None, f"tcp:{host}:{port}")
        self.addr = (host or "127.0.0.1", port)
        self._next_try = 0.0
        self._connect()

    def _connect(self) -> None:
        if time.monotonic() < self._next_try:
            return
        self._next_try = time.monotonic() + 1.0
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.settimeout(0.2)
        try:
            s.connect(self.addr)
        except OSError:
            s.close()
            return
        s.setblocking(False)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = s

    def _lost(self) -> None:
        self._drop()  # not closed: reconnect later

    def recv(self) -> bytes:
        if self.sock is None:
            self._connect()
        return super().recv()

    def send(self, data: bytes) -> None:
        if self.sock is None:
            self._connect()
        super().send(data)


class TcpServer:
    def __init__(self, host: str, port: int):
        self.name = f"tcpin:{host}:{port}"
        self.sock = _listening_socket(socket.SOCK_STREAM, host, port, self.name)
        self.sock.listen(8)
        self.closed = False

    @property
    def bound_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def fileno(self):
        return self.sock.fileno()

    def accept(self) -> list[TcpStreamPort]:
        out = []
        while True:
            try:
                s, addr = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                if exc.errno in (errno.EMFILE, errno.ENFILE):
                    break
                raise
            s.setblocking(False)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            out.append(TcpStreamPort(s, f"{self.name}<-{addr[0]}:{addr[1]}"))
        return out

    def close(self) -> None:
        self.closed = True
        self.sock.close()


class PipePort(Port):
    """One end of an in-process byte pipe (a participant living in the SITL's own loop)."""

    def __init__(self, name: str):
        self.name = name
        self.inbox: deque[bytes] = deque()
        self.peer: PipePort | None = None

    @classmethod
    def pair(cls, a: str, b: str) -> tuple["PipePort", "PipePort"]:
        x, y = cls(a), cls(b)
        x.peer, y.peer = y, x
        return x, y

    def pending(self) -> bool:
        return bool(self.inbox)

    def recv(self) -> bytes:
        if not self.inbox:
            return b""
        data = b"".join(self.inbox)
        self.inbox.clear()
        return data

    def send(self, data: bytes) -> None:
        if self.peer is not None and not self.peer.closed:
            self.peer.inbox.append(bytes(data))


class MavutilPort(Port):
    """Any other pymavlink URL (serial devices); only its byte I/O is used."""

    def __init__(self, url: str):
        from pymavlink import mavutil

        self.name = url
        try:
            self.conn = mavutil.mavlink_connection(url, autoreconnect=True)
        except Exception as exc:  # pymavlink raises many kinds for a bad device
            raise InputError(f"--endpoint {url}: cannot open ({exc})") from None
        self.errors = 0

    def fileno(self):
        fd = getattr(self.conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    def recv(self) -> bytes:
        try:
            return bytes(self.conn.recv(4096) or b"")
        except Exception:  # noqa: BLE001 - pymavlink's devices raise many kinds: counted, the link goes on
            self.recv_errors += 1
            return b""

    def send(self, data: bytes) -> None:
        try:
            self.conn.write(data)
        except Exception:
            self.errors += 1

    def close(self) -> None:
        self.closed = True
        self.conn.close()


def parse_endpoint(url: str, flag: str = "--endpoint") -> tuple[str, str, int] | None:
    """(kind, host, port) of a network URL, None for a device path; InputError naming the flag if bad."""
    m = _URL.match(url.strip())
    if not m:
        if url.startswith(("udp", "tcp")):
            raise InputError(f"{flag} {url}: expected udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT or "
                            "tcp:HOST:PORT")
        return None
    kind, host, port = m.group(1), m.group(2), int(m.group(3))
    if port > 65535:
        raise InputError(f"{flag} {url}: port must be 0..65535")
    if port == 0 and kind in ("udpout", "tcp"):
        raise InputError(f"{flag} {url}: {kind} needs the peer's port")
    return kind, host, port


def open_endpoint(url: str, flag: str = "--endpoint"):
    """A Port or a TcpServer for one URL (`flag` names the option it came from in errors)."""
    try:
        return _open(url, flag)
    except InputError as exc:
        if flag == "--endpoint":
            raise
        raise InputError(str(exc).replace("--endpoint", flag, 1)) from None


def _open(url: str, flag: str):
    parsed = parse_endpoint(url, flag)
    if parsed is None:
        return MavutilPort(url)
    kind, host, port = parsed
    if kind == "udpout":
        return UdpOutPort(host, port)
    if kind in ("udpin", "udp"):
        return UdpInPort(host, port)
    if kind == "tcpin":
        return TcpServer(host, port)
    return TcpClientPort(host, port)
