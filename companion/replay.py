"""A recorded flight through the companion again (SPEC section 7: "a replay of a tlog through the
companion works").

The tlog's packets are read in order and grouped by their timestamp (an autopilot writes one
instant's telemetry with one timestamp). The vehicle's id is latched from its first heartbeat as on
a live link; the mission, fence and rally uploads addressed to the companion are taken from the
recorded MISSION_COUNT / MISSION_ITEM_INT exchange (our answers go nowhere); telemetry reaches the
same decision loop (copilot.py) as live, with the log's clock for its waits. Each step's advice is
compared with the advice recorded in the log for that step, when there is one.

With an episode budget and the seed and particle count of the recorded run, the replay decides what
the live companion decided, step for step; with a time budget it shows what this machine's planner
makes of the same observations.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from companion import mavlink as dialect
from companion.copilot import Copilot, CopilotConfig
from companion.link import COMPANION_COMPONENT, TELEMETRY, Health, is_autopilot_heartbeat
from companion.mission_inbox import MissionInbox
from scenarios.errors import UserError


class _Silent:
    """The MAVLink object a replay encodes with: identity only, nothing is transmitted."""

    def __init__(self, mod) -> None:
        self.mav = mod.MAVLink(None, srcSystem=0, srcComponent=COMPANION_COMPONENT, use_native=False)


class ReplayLink:
    """Stands in for CompanionLink: the log is the input, what the companion would send is kept."""

    def __init__(self, world) -> None:
        self.router = _Silent(dialect.mavlink())
        self.sent: list = []
        self.texts: list[tuple[int, str]] = []
        self.inbox = MissionInbox(self.router.mav, lambda msg: None, world)
        self.health = Health()
        self.autopilot: tuple[int, int] | None = None
        self.interval_results: dict = {}
        self.events: list[dict] = []

    def post(self, msg) -> None:
        self.sent.append(msg)

    def statistics(self) -> dict:
        """CompanionLink.statistics for the summary: nothing is transmitted in a replay."""
        return {"posted": len(self.sent), "replay": True}

    def statustext(self, severity: int, text: str) -> None:
        self.texts.append((severity, text[:50]))

    def latch(self, msg) -> bool:
        if not is_autopilot_heartbeat(msg):
            return False
        self.autopilot = (msg.get_srcSystem(), msg.get_srcComponent())
        self.router.mav.srcSystem = self.autopilot[0]
        self.events.append({"event": "latched", "system": self.autopilot[0]})
        return True


@dataclass
class ReplayResult:
    steps: list[dict] = field(default_factory=list)   # one record per advice
    recorded: int = 0                                  # steps with a recorded advice to compare with
    agreed: int = 0
    summary: dict = field(default_factory=dict)

    @property
    def agreement(self) -> float | None:
        return self.agreed / self.recorded if self.recorded else None


def replay(path: Path, world, config: CopilotConfig) -> ReplayResult:
    try:
        log = dialect.connection(str(path))
    except OSError as exc:
        raise UserError(f"{path}: cannot read ({exc.strerror})") from None
    link = ReplayLink(world)
    clock = {"t": 0.0}
    copilot = Copilot(world, link, config, clock=lambda: clock["t"])
    recorded: dict[int, int] = {}
    batch: list = []
    batch_t = None
    result = ReplayResult()
    packets = 0

    def flush() -> None:
        for m in batch:
            copilot.feed(m)
        batch.clear()
        before = len(link.sent)
        if copilot.maybe_step():
            for msg in link.sent[before:]:
                if msg.get_type() == "SM2P_ADVICE":
                    result.steps.append({"step": int(msg.step), "action": int(msg.suggested_action),
                                         "mission_action": int(msg.mission_action),
                                         "expected_value": float(msg.expected_value), "flags": int(msg.flags)})

    try:
        while True:
            m = log.recv_match()
            if m is None:
                break
            packets += 1
            kind = m.get_type()
            if kind == "BAD_DATA":
                continue
            t = float(getattr(m, "_timestamp", 0.0))
            if batch_t is not None and t != batch_t:
                flush()
            batch_t = t
            clock["t"] = t
            src = (m.get_srcSystem(), m.get_srcComponent())
            if link.autopilot is None:
                if kind == "HEARTBEAT":
                    link.latch(m)
                continue
            if kind == "SM2P_ADVICE" and src == (link.autopilot[0], COMPANION_COMPONENT):
                recorded.setdefault(int(m.step), int(m.suggested_action))
            elif kind == "SM2P_CLOUD_CEILING":
                link.inbox.on_ceiling(m)
            elif kind.startswith("MISSION_") and src != (link.autopilot[0], COMPANION_COMPONENT):
                link.inbox.handle(m)
            elif src[0] == link.autopilot[0] and kind in TELEMETRY:
                batch.append(m)
        flush()
    finally:
        copilot.close()
    if packets == 0:
        raise UserError(f"{path}: no MAVLink packets (not a tlog?)")
    if link.autopilot is None:
        raise UserError(f"{path}: no autopilot heartbeat in the log")
    for rec in result.steps:
        if rec["step"] in recorded:
            rec["recorded_action"] = recorded[rec["step"]]
            result.recorded += 1
            result.agreed += int(recorded[rec["step"]] == rec["action"])
    result.summary = copilot.summary()
    return result
