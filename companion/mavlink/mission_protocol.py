"""The MAVLink mission protocol (missions, geofences, rally points), both ends, without a transport.

`PlanReceiver` is the vehicle/component side: it accepts uploads (MISSION_COUNT -> MISSION_REQUEST_INT
-> MISSION_ITEM_INT ... -> MISSION_ACK), serves downloads (MISSION_REQUEST_LIST -> MISSION_COUNT ->
items) and MISSION_CLEAR_ALL, one plan per mission type. `PlanUploader` is the ground-station side of
one upload. Both take the pymavlink `MAVLink` object of their own identity (to encode) and a `send`
callable (to transmit; a router may deliver it to one link), and are driven by `handle(msg)` for every
received message and `poll()` for their timeouts. The SITL (fences), mission control (uploads) and the
companion (victims, fences, rally points) share this one implementation.

Rules followed (MAVLink developer guide, "Mission Protocol"):
- A plan is replaced only when an upload completes and validates: a failed, timed-out or cancelled
  upload leaves the previous plan untouched (atomic commit).
- Every message that expects an answer is re-sent after `timeout_s` (default 1.5 s) up to `retries`
  (default 5) times; then the transfer is abandoned and the peer told so with MISSION_ACK
  MAV_MISSION_OPERATION_CANCELLED.
- An item arriving out of order makes the receiver re-request the item it expects (a lost item is
  re-requested, not skipped); a duplicate of an item already stored is ignored.
- MISSION_ACK MAV_MISSION_OPERATION_CANCELLED from the peer cancels the transfer.
- One transfer at a time per receiver; another partner trying meanwhile gets MAV_MISSION_DENIED.
- If the final MISSION_ACK is lost, the uploader re-sends its last item; the receiver answers it with
  the same ACK again instead of starting over.
- MISSION_ITEM (float) and MISSION_REQUEST (deprecated) are accepted from older peers and answered in
  kind, so a ground station such as MAVProxy can upload and download by hand.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable

MISSION = 0
FENCE = 1
RALLY = 2
ALL_TYPES = 255

ACCEPTED = 0
ERROR = 1
UNSUPPORTED = 3
NO_SPACE = 4
INVALID_SEQUENCE = 13
DENIED = 14
CANCELLED = 15

# Frames whose x/y are latitude/longitude (MISSION_ITEM carries degrees, MISSION_ITEM_INT degE7).
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})

TYPE_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally"}


@dataclass(frozen=True)
class ProtocolTiming:
    """Timeouts and retries (the guide's defaults) and the largest plan accepted."""

    timeout_s: float = 1.5
    retries: int = 5
    max_items: int = 1000


@dataclass(frozen=True)
class PlanItem:
    """One mission/fence/rally item as MISSION_ITEM_INT carries it (x, y: degE7 in global frames)."""

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = MISSION
    current: int = 0
    autocontinue: int = 1

    @property
    def lat(self) -> float:
        return self.x * 1e-7

    @property
    def lon(self) -> float:
        return self.y * 1e-7

    @classmethod
    def from_message(cls, msg) -> "PlanItem":
        """From MISSION_ITEM_INT, or from the float MISSION_ITEM (degrees, or metres in local frames)."""
        if msg.get_type() == "MISSION_ITEM":
            scale = 1e7 if msg.frame in GLOBAL_FRAMES else 1e4
            x, y = int(round(msg.x * scale)), int(round(msg.y * scale))
        else:
            x, y = int(msg.x), int(msg.y)
        return cls(seq=int(msg.seq), frame=int(msg.frame), command=int(msg.command), param1=float(msg.param1),
                   param2=float(msg.param2), param3=float(msg.param3), param4=float(msg.param4), x=x, y=y,
                   z=float(msg.z), mission_type=int(getattr(msg, "mission_type", MISSION) or 0),
                   current=int(msg.current), autocontinue=int(msg.autocontinue))

    def to_message(self, mav, target_system: int, target_component: int, as_float: bool = False):
        if as_float:
            scale = 1e-7 if self.frame in GLOBAL_FRAMES else 1e-4
            return mav.mission_item_encode(target_system, target_component, self.seq, self.frame, self.command,
                                           self.current, self.autocontinue, self.param1, self.param2,
                                           self.param3, self.param4, self.x * scale, self.y * scale, self.z,
                                           self.mission_type)
        return mav.mission_item_int_encode(target_system, target_component, self.seq, self.frame, self.command,
                                           self.current, self.autocontinue, self.param1, self.param2,
                                           self.param3, self.param4, self.x, self.y, self.z, self.mission_type)


def renumber(items, mission_type: int) -> tuple[PlanItem, ...]:
    """Items as one plan of `mission_type`, seq 0..n-1 in order."""
    return tuple(replace(it, seq=k, mission_type=mission_type) for k, it in enumerate(items))


def _mission_type(msg) -> int:
    return int(getattr(msg, "mission_type", MISSION) or 0)


Sender = Callable[[object], None]
Logger = Callable[[str, dict], None]


def _no_log(event: str, data: dict) -> None:
    return None


# -- the vehicle / component side -------------------------------------------------------------------

@dataclass
class _Transfer:
    kind: str                      # "upload" (we receive) or "download" (we serve)
    partner: tuple[int, int]
    mission_type: int
    count: int
    items: list = field(default_factory=list)  # upload: received so far; download: the snapshot
    expected: int = 0              # upload: next seq wanted
    last_sent: object = None       # the message to re-send on timeout
    deadline: float = 0.0
    retries_left: int = 0
    legacy: bool = False           # the peer speaks MISSION_REQUEST / MISSION_ITEM (float)


class PlanReceiver:
    """Receives and serves the plans of one MAVLink component (see the module docstring).

    validate(mission_type, items) -> MAV_MISSION_RESULT (0 accepts) may refuse a complete upload with
    a specific code (unsupported command or frame, invalid parameter); the old plan then stays.
    on_commit(mission_type, items, partner) runs after a plan was replaced (also by a clear).
    """

    def __init__(self, mav, send: Sender | None = None, *, mission_types=(MISSION, FENCE, RALLY),
                 timing: ProtocolTiming = ProtocolTiming(), validate=None, on_commit=None,
                 accept_component_broadcast: bool = True, log: Logger = _no_log,
                 clock: Callable[[], float] = time.monotonic):
        self.mav = mav
        self.send = send or mav.send
        self.mission_types = frozenset(mission_types)
        self.timing = timing
        self.validate = validate
        self.on_commit = on_commit
        self.accept_component_broadcast = accept_component_broadcast
        self.log = log
        self.clock = clock
        self.plans: dict[int, tuple[PlanItem, ...]] = {t: () for t in self.mission_types}
        self.versions: dict[int, int] = {t: 0 for t in self.mission_types}
        self.transfer: _Transfer | None = None
        self._last_result: tuple | None = None  # (partner, mission_type, count, result, until)
        self.stats = {"uploads_accepted": 0, "uploads_rejected": 0, "uploads_abandoned": 0, "downloads": 0,
                      "items_rerequested": 0}

    # -- addressing ----------------------------------------------------------------------------
    @property
    def identity(self) -> tuple[int, int]:
        return self.mav.srcSystem, self.mav.srcComponent

    def _for_us(self, msg) -> bool:
        sysid, compid = self.identity
        if getattr(msg, "target_system", None) != sysid:
            return False
        tc = msg.target_component
        return tc == compid or (tc == 0 and self.accept_component_broadcast)

    def _ack(self, partner, mission_type: int, result: int) -> None:
        self.send(self.mav.mission_ack_encode(partner[0], partner[1], result, mission_type))

    def _arm(self, t: _Transfer, msg) -> None:
        t.last_sent = msg
        t.deadline = self.clock() + self.timing.timeout_s
        self.send(msg)

    def _request(self, t: _Transfer) -> None:
        p = t.partner
        if t.legacy:
            msg = self.mav.mission_request_encode(p[0], p[1], t.expected, t.mission_type)
        else:
            msg = self.mav.mission_request_int_encode(p[0], p[1], t.expected, t.mission_type)
        self._arm(t, msg)

    # -- entry points --------------------------------------------------------------------------
    def handle(self, msg) -> bool:
        """Process one received message; True when it belonged to the mission protocol and was for us."""
        kind = msg.get_type()
        if kind not in _RECEIVER_HANDLERS or not self._for_us(msg):
            return False
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        _RECEIVER_HANDLERS[kind](self, msg, partner)
        return True

    def poll(self) -> None:
        """Re-send what timed out; abandon a transfer whose retries are spent (old plan kept)."""
        t = self.transfer
        if t is None or self.clock() < t.deadline:
            return
        if t.retries_left <= 0:
            self.log("transfer_abandoned", {"kind": t.kind, "mission_type": t.mission_type, "partner": t.partner,
                                            "received": len(t.items) if t.kind == "upload" else None})
            if t.kind == "upload":
                self.stats["uploads_abandoned"] += 1
            self._ack(t.partner, t.mission_type, CANCELLED)
            self.transfer = None
            return
        t.retries_left -= 1
        if t.kind == "upload":
            self.stats["items_rerequested"] += 1
        t.deadline = self.clock() + self.timing.timeout_s
        self.send(t.last_sent)

    @property
    def busy(self) -> bool:
        return self.transfer is not None

    # -- upload (we receive) -------------------------------------------------------------------
    def _on_count(self, msg, partner) -> None:
        mtype, count = _mission_type(msg), int(msg.count)
        t = self.transfer
        if t is not None and t.partner != partner:
            self._ack(partner, mtype, DENIED)
            return
        if mtype not in self.mission_types:
            self._ack(partner, mtype, UNSUPPORTED)
            return
        if count > self.timing.max_items:
            self._ack(partner, mtype, NO_SPACE)
            return
        if (t is not None and t.kind == "upload" and t.mission_type == mtype and t.count == count
                and t.expected == 0):
            self._request(t)  # our first request was lost: the sender repeated its count
            return
        self.transfer = None
        if count == 0:
            self._commit(partner, mtype, [])
            return
        t = _Transfer("upload", partner, mtype, count, retries_left=self.timing.retries)
        self.transfer = t
        self.log("upload_started", {"mission_type": mtype, "count": count, "partner": partner})
        self._request(t)

    def _on_item(self, msg, partner) -> None:
        mtype, seq = _mission_type(msg), int(msg.seq)
        t = self.transfer
        if t is None or t.kind != "upload" or t.partner != partner or t.mission_type != mtype:
            last = self._last_result
            if (last and last[0] == partner and last[1] == mtype and seq == last[2] - 1
                    and self.clock() < last[4]):
                self._ack(partner, mtype, last[3])  # our final ACK was lost
            return
        if msg.get_type() == "MISSION_ITEM":
            t.legacy = True
        if seq < t.expected:
            return  # a duplicate (our re-request crossed it): already stored
        if seq > t.expected:
            self.stats["items_rerequested"] += 1
            self._request(t)  # one was lost: ask for it again
            return
        t.items.append(PlanItem.from_message(msg))
        t.expected += 1
        t.retries_left = self.timing.retries
        if t.expected < t.count:
            self._request(t)
            return
        self.transfer = None
        self._commit(partner, mtype, t.items)

    def _commit(self, partner, mtype: int, items: list) -> None:
        items = renumber(items, mtype)
        result = ACCEPTED if self.validate is None else int(self.validate(mtype, items))
        if result == ACCEPTED:
            self.plans[mtype] = items
            self.versions[mtype] += 1
            self.stats["uploads_accepted"] += 1
            self.log("plan_committed", {"mission_type": mtype, "count": len(items), "partner": partner,
                                        "version": self.versions[mtype]})
            if self.on_commit is not None:
                self.on_commit(mtype, items, partner)
        else:
            self.stats["uploads_rejected"] += 1
            self.log("upload_rejected", {"mission_type": mtype, "count": len(items), "partner": partner,
                                         "result": result})
        self._last_result = (partner, mtype, len(items), result, self.clock() + self.timing.timeout_s
                             * (self.timing.retries + 1))
        self._ack(partner, mtype, result)

    def _on_ack(self, msg, partner) -> None:
        t = self.transfer
        if t is None or t.partner != partner or t.mission_type != _mission_type(msg):
            return
        if t.kind == "download":
            self.stats["downloads"] += 1
            self.transfer = None
            return
        if msg.type != ACCEPTED:  # the uploader cancelled or gave up: keep the old plan
            self.log("upload_cancelled_by_peer", {"mission_type": t.mission_type, "partner": partner,
                                                  "result": int(msg.type), "received": len(t.items)})
            self.stats["uploads_abandoned"] += 1
            self.transfer = None

    def _on_clear(self, msg, partner) -> None:
        mtype = _mission_type(msg)
        types = sorted(self.mission_types) if mtype == ALL_TYPES else [mtype]
        if any(m not in self.mission_types for m in types):
            self._ack(partner, mtype, UNSUPPORTED)
            return
        t = self.transfer
        if t is not None and t.partner != partner:
            self._ack(partner, mtype, DENIED)
            return
        self.transfer = None
        for m in types:
            self.plans[m] = ()
            self.versions[m] += 1
            if self.on_commit is not None:
                self.on_commit(m, (), partner)
        self.log("plan_cleared", {"mission_type": mtype, "partner": partner})
        self._ack(partner, mtype, ACCEPTED)

    # -- download (we serve) -------------------------------------------------------------------
    def _on_request_list(self, msg, partner) -> None:
        mtype = _mission_type(msg)
        if mtype not in self.mission_types:
            self._ack(partner, mtype, UNSUPPORTED)
            return
        t = self.transfer
        if t is not None and t.partner != partner:
            self._ack(partner, mtype, DENIED)
            return
        plan = self.plans[mtype]
        count_msg = self.mav.mission_count_encode(partner[0], partner[1], len(plan), mtype)
        if not plan:
            self.transfer = None
            self.send(count_msg)
            return
        t = _Transfer("download", partner, mtype, len(plan), items=list(plan), retries_left=self.timing.retries)
        self.transfer = t
        self._arm(t, count_msg)

    def _on_request(self, msg, partner) -> None:
        mtype, seq = _mission_type(msg), int(msg.seq)
        t = self.transfer
        if t is not None and t.kind == "download" and t.partner == partner and t.mission_type == mtype:
            items = t.items
        elif t is None and mtype in self.mission_types:
            items = list(self.plans[mtype])  # a request without a list first: serve the current plan
        else:
            return
        if not 0 <= seq < len(items):
            self._ack(partner, mtype, INVALID_SEQUENCE)
            return
        item = items[seq].to_message(self.mav, partner[0], partner[1], as_float=msg.get_type() == "MISSION_REQUEST")
        if t is not None:
            t.retries_left = self.timing.retries
            self._arm(t, item)
        else:
            self.send(item)


_RECEIVER_HANDLERS = {
    "MISSION_COUNT": PlanReceiver._on_count,
    "MISSION_ITEM_INT": PlanReceiver._on_item,
    "MISSION_ITEM": PlanReceiver._on_item,
    "MISSION_ACK": PlanReceiver._on_ack,
    "MISSION_CLEAR_ALL": PlanReceiver._on_clear,
    "MISSION_REQUEST_LIST": PlanReceiver._on_request_list,
    "MISSION_REQUEST_INT": PlanReceiver._on_request,
    "MISSION_REQUEST": PlanReceiver._on_request,
}


# -- the ground-station side ------------------------------------------------------------------------

class PlanUploader:
    """One upload of a plan to (target_system, target_component).

    state: "idle" -> "sending" -> "done" | "failed". `result` is the MAV_MISSION_RESULT of the peer's
    MISSION_ACK (or CANCELLED after a timeout or cancel()); `error` says why it failed in words.
    """

    def __init__(self, mav, send: Sender | None, target_system: int, target_component: int, mission_type: int,
                 items, *, timing: ProtocolTiming = ProtocolTiming(), log: Logger = _no_log,
                 clock: Callable[[], float] = time.monotonic, label: str = ""):
        self.mav = mav
        self.send = send or mav.send
        self.target = (int(target_system), int(target_component))
        self.mission_type = int(mission_type)
        self.items = renumber(items, self.mission_type)
        self.timing = timing
        self.log = log
        self.clock = clock
        self.label = label or TYPE_NAMES.get(self.mission_type, str(self.mission_type))
        self.state = "idle"
        self.result: int | None = None
        self.error = ""
        self.requested: list[int] = []   # every seq the peer asked for, in order (re-requests included)
        self.resends = 0
        self._last_sent = None
        self._deadline = 0.0
        self._retries_left = timing.retries
        self._highest = -1

    @property
    def finished(self) -> bool:
        return self.state in ("done", "failed")

    def start(self) -> None:
        self.state = "sending"
        self.log("upload_started", {"label": self.label, "mission_type": self.mission_type,
                                    "count": len(self.items), "target": self.target})
        self._arm(self.mav.mission_count_encode(*self.target, len(self.items), self.mission_type))

    def cancel(self) -> None:
        if self.finished:
            return
        self.send(self.mav.mission_ack_encode(*self.target, CANCELLED, self.mission_type))
        self._fail(CANCELLED, "cancelled")

    def _arm(self, msg) -> None:
        self._last_sent = msg
        self._deadline = self.clock() + self.timing.timeout_s
        self.send(msg)

    def _fail(self, result: int, why: str) -> None:
        self.state, self.result, self.error = "failed", result, why
        self.log("upload_failed", {"label": self.label, "mission_type": self.mission_type, "target": self.target,
                                   "result": result, "why": why})

    def handle(self, msg) -> bool:
        if self.state != "sending":
            return False
        kind = msg.get_type()
        if kind not in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"):
            return False
        if (msg.get_srcSystem(), msg.get_srcComponent()) != self.target or _mission_type(msg) != self.mission_type:
            return False
        if (msg.target_system, msg.target_component) != (self.mav.srcSystem, self.mav.srcComponent):
            return False
        if kind == "MISSION_ACK":
            self.log("ack", {"label": self.label, "mission_type": self.mission_type, "target": self.target,
                             "result": int(msg.type), "items_sent": self._highest + 1, "count": len(self.items)})
            if msg.type == ACCEPTED:
                self.state, self.result = "done", ACCEPTED
            else:
                self._fail(int(msg.type), "refused by the receiver")
            return True
        seq = int(msg.seq)
        self.requested.append(seq)
        if not 0 <= seq < len(self.items):
            self.send(self.mav.mission_ack_encode(*self.target, INVALID_SEQUENCE, self.mission_type))
            self._fail(INVALID_SEQUENCE, f"receiver asked for item {seq} of {len(self.items)}")
            return True
        if seq > self._highest:
            self._highest = seq
            self._retries_left = self.timing.retries  # progress: a fresh retry budget
        self._arm(self.items[seq].to_message(self.mav, *self.target, as_float=kind == "MISSION_REQUEST"))
        return True

    def poll(self) -> None:
        if self.state != "sending" or self.clock() < self._deadline:
            return
        if self._retries_left <= 0:
            self.send(self.mav.mission_ack_encode(*self.target, CANCELLED, self.mission_type))
            self._fail(CANCELLED, f"no answer after {self.timing.retries} retries")
            return
        self._retries_left -= 1
        self.resends += 1
        self._deadline = self.clock() + self.timing.timeout_s
        self.send(self._last_sent)
