"""The mission as the ground station uploads it to the companion (SPEC section 7, plan_items.py).

The companion is a mission-protocol component of its own (component 191): it keeps three plans,
each replaced only by a complete upload that validates (a failed upload leaves the old one):
- the mission plan: its MAV_CMD_NAV_LAND items are the victims, named as a ground station shows
  them: "item N" (N the item's seq), "Victim #K (item N)" when the item carries the victim's number K
  in param3 (plan_items.victim_label); a new victim is announced by uploading the list again with it
  appended;
- the rally plan: its first rally point is the hospital (the goal area is the sphere of the
  scenario's goal radius around it);
- the fence plan: its exclusion circles and polygons are the no-fly zones (all altitudes).
The cloud ceiling comes as SM2P_CLOUD_CEILING (broadcast by mission control).

Uploads are validated against the mission map before they are accepted: a victim or a hospital
outside the map or at sea is refused with MAV_MISSION_INVALID_PARAM5_X and a reason in STATUSTEXT.

`MissionInbox` runs in the companion's link thread (the protocol needs prompt answers); each accepted
plan becomes a `MissionUpdate` that the decision loop applies at its next step.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING

from companion.mavlink.mission_protocol import ACCEPTED, FENCE, MISSION, RALLY, PlanReceiver, ProtocolTiming
from companion.mavlink.plan_items import PlanError, decode_fence, decode_rally, decode_victims, victim_label
from companion.mavlink.enums import MAV_MISSION_INVALID_PARAM5_X

if TYPE_CHECKING:     # scenarios.world imports the terrain stack (seconds): not before the link is up
    from scenarios.world import Site



@dataclass(frozen=True)
class MissionUpdate:
    kind: str                       # "victims" | "hospital" | "zones" | "ceiling"
    victims: tuple[Site, ...] = ()
    victim_seqs: tuple[int, ...] = ()  # each victim's mission item seq (the advice's target id)
    hospital: Site | None = None
    zones: tuple = ()               # NoFlyZone, local frame
    ceiling_m: float = math.nan
    version: int = 0


class MissionInbox:
    def __init__(self, mav, send, world, timing: ProtocolTiming = ProtocolTiming(), log=None) -> None:
        self.world = world
        self.updates: list[MissionUpdate] = []
        self.rejections: list[str] = []
        self._lock = threading.Lock()       # the link thread posts, the decision loop takes
        self._log = log
        self.receiver = PlanReceiver(mav, send, mission_types=(MISSION, FENCE, RALLY), timing=timing,
                                     validate=self._validate, on_commit=self._on_commit, log=self._protocol_log)

    # -- validation against the map ------------------------------------------------------------
    def _site(self, name: str, lat: float, lon: float, step: int = 0) -> Site:
        from scenarios.world import Site

        w = self.world
        n, e = w.frame.to_local(lat, lon)
        return Site(name, lat, lon, float(n), float(e), float(w.terrain.elevation(float(n), float(e))), step)

    def _check_point(self, what: str, lat: float, lon: float) -> None:
        w = self.world
        if not bool(w.scenario.map.bounds().contains(lat, lon)):
            raise PlanError(MAV_MISSION_INVALID_PARAM5_X, f"{what} ({lat:.5f}, {lon:.5f}) is outside the mission map")
        n, e = w.frame.to_local(lat, lon)
        if not bool(w.terrain.contains(float(n), float(e))) or float(w.terrain.elevation(float(n), float(e))) <= 0.0:
            raise PlanError(MAV_MISSION_INVALID_PARAM5_X, f"{what} ({lat:.5f}, {lon:.5f}) is at sea or off the terrain")

    def _validate(self, mission_type: int, items) -> int:
        try:
            if mission_type == MISSION:
                for v in decode_victims(items):
                    self._check_point(f"mission item {v.seq} (victim)", v.lat, v.lon)
            elif mission_type == RALLY:
                for k, (lat, lon, _) in enumerate(decode_rally(items)):
                    self._check_point(f"rally item {k} (hospital)", lat, lon)
            elif mission_type == FENCE:
                decode_fence(items)
        except PlanError as exc:
            self._post_rejection(str(exc))
            return exc.result
        return ACCEPTED

    # -- accepted plans --------------------------------------------------------------------------
    def _on_commit(self, mission_type: int, items, partner) -> None:
        version = self.receiver.versions[mission_type]
        if mission_type == MISSION:
            decoded = decode_victims(items)
            # Named as the ground station shows the plan: the item's number, and the victim's own
            # number when the item carries it (plan_items.victim_label).
            victims = tuple(self._site(victim_label(v), v.lat, v.lon) for v in decoded)
            self._post(MissionUpdate("victims", victims=victims, victim_seqs=tuple(v.seq for v in decoded),
                                     version=version))
        elif mission_type == RALLY:
            points = decode_rally(items)
            if points:
                lat, lon, _ = points[0]
                self._post(MissionUpdate("hospital", hospital=self._site(self.world.hospital.name, lat, lon),
                                                  version=version))
        elif mission_type == FENCE:
            from scenarios.fence import fence_zones  # the zones' geometry stack: not before the link is up

            zones = tuple(fence_zones(decode_fence(items), self.world.frame))
            self._post(MissionUpdate("zones", zones=zones, version=version))

    def on_ceiling(self, msg) -> None:
        c = float(msg.ceiling_m)
        if not math.isfinite(c) or not -500.0 < c < 20_000.0:
            self._post_rejection(f"SM2P_CLOUD_CEILING ceiling_m {c} is not a ceiling")
            return
        self._post(MissionUpdate("ceiling", ceiling_m=c, version=int(msg.report_seq)))

    def _post(self, update: MissionUpdate) -> None:
        with self._lock:
            self.updates.append(update)

    def _post_rejection(self, why: str) -> None:
        with self._lock:
            self.rejections.append(why)

    def _protocol_log(self, event: str, data: dict) -> None:
        if self._log is not None:
            self._log(event, data)

    # -- link-thread entry points ------------------------------------------------------------
    def handle(self, msg) -> bool:
        return self.receiver.handle(msg)

    def poll(self) -> None:
        self.receiver.poll()

    def take(self) -> tuple[list[MissionUpdate], list[str]]:
        """The updates and rejections since the last call."""
        with self._lock:
            updates, self.updates = self.updates, []
            rejections, self.rejections = self.rejections, []
        return updates, rejections
