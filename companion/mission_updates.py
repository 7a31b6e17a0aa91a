"""The mission as mission control uploads it (companion/mission_inbox.py), applied to the co-pilot's
own world at a step: the victims, the hospital, the no-fly zones and the cloud ceiling.

The world's map comes from the scenario file; its mission only from here. A victim list that grows
keeps the earlier victims' indices (and their status); another list keeps only who is on board. Zones
are matched by shape: an upload that repeats a zone changes nothing, a zone left out is deactivated.
The planner is told through the agent passed in; a change that the guide cannot take in place
rebuilds the agent (`rebuild_agent`, which returns the new one).
"""
from __future__ import annotations

from dataclasses import replace
from typing import Callable, NamedTuple


def zone_key(z) -> tuple:
    """A zone's shape, rounded to 0.1 m: the same zone uploaded again has the same key."""
    if z.is_circle:
        return ("c", round(z.centre[0], 1), round(z.centre[1], 1), round(float(z.radius), 1))
    return ("p",) + tuple((round(a, 1), round(b, 1)) for a, b in z.outline)


class AppliedUpdates(NamedTuple):
    zones_added: list        # the new zones (named), for the tree's repair
    changed: bool            # the mission changed under a running agent: re-plan
    new_victim_list: bool    # a victim list came in (whatever it held)


class MissionUpdates:
    """The uploads waiting for the next step, and what the ones applied made of the world.

    `world` (the co-pilot's own) and `status` (shared with the agent) are changed in place."""

    def __init__(self, world, status, ceiling: float) -> None:
        self.world = world
        self.status = status
        self.ceiling = ceiling
        self.have_victims = False
        self.have_hospital = False
        self.zone_keys: dict[tuple, str] = {}       # zone_key -> the zone's name in the world
        self.victim_seqs: dict[tuple, int] = {}     # (lat, lon) -> mission item seq
        self.pending: list = []

    # ----- before the step ----------------------------------------------------------------------
    def receive(self, updates: list) -> None:
        """Accepted uploads, applied at the next step."""
        self.pending.extend(updates)
        for u in updates:
            if u.kind == "victims":
                self.have_victims = True
            elif u.kind == "hospital":
                self.have_hospital = True

    def missing(self) -> list[str]:
        """What the first advice is still waiting for."""
        return [n for n, ok in (("victims", self.have_victims), ("hospital", self.have_hospital)) if not ok]

    def stop_waiting(self) -> None:
        """Plan with what there is: the scenario's hospital, no victims."""
        self.have_victims = self.have_hospital = True

    def forget_flight(self) -> None:
        """A new flight: nobody on board or attempted, every victim of the uploaded list to find."""
        self.status.on_board.clear()
        self.status.attempted.clear()
        self.status.known = set(range(len(self.world.victims)))

    # ----- at the step --------------------------------------------------------------------------
    def apply(self, agent, belief, rebuild_agent: Callable[[], object],
              on_victim_list: Callable[[], None] = lambda: None) -> AppliedUpdates:
        """Every pending upload in the order it came; `agent` and `belief` may be None (the first
        step). The guide learns each change from the particles (the start state without a belief).
        `on_victim_list` is called as a victim list is met, before it is applied: the uploads are
        taken off the queue first, so a later one that raises must not lose it."""
        updates, self.pending = self.pending, []
        zones_added: list = []
        changed = victim_list = False
        particles = belief.particles if belief is not None else self.world.start_state[None, :]
        for u in updates:
            if u.kind == "victims":
                victim_list = True
                on_victim_list()
                grew, agent = self._set_victims(u.victims, particles, agent, rebuild_agent)
                changed |= grew
                self.victim_seqs = {(v.lat, v.lon): seq for v, seq in zip(u.victims, u.victim_seqs)}
            elif u.kind == "hospital":
                self.world.hospital = u.hospital
                if agent is not None:
                    agent = rebuild_agent()
                    changed = True
            elif u.kind == "zones":
                added = self._apply_zones(u.zones, agent, particles)
                if added is not None:
                    zones_added += added
                    changed = True
            elif u.kind == "ceiling" and u.ceiling_m != self.ceiling:
                changed |= self._set_ceiling(u.ceiling_m, agent, belief, particles)
        return AppliedUpdates(zones_added, changed, victim_list)

    def _set_victims(self, victims, particles, agent, rebuild_agent) -> tuple[bool, object]:
        """(whether a running agent must re-plan, the agent now)."""
        old = [(v.lat, v.lon) for v in self.world.victims]
        new = [(v.lat, v.lon) for v in victims]
        if new[:len(old)] == old:
            # The list grew: earlier victims keep their index (and their status).
            self.world.victims = tuple(self.world.victims) + tuple(victims[len(old):])
            added = range(len(old), len(new))
            for i in added:
                self.status.known.add(i)
                if agent is not None:
                    agent.guide.on_victim(i, particles)
            return bool(added) and agent is not None, agent
        # Another list: what was picked up stays on board; the rest is the new list.
        board = {old[i] for i in self.status.on_board}
        self.world.victims = tuple(victims)
        self.status.known = set(range(len(new)))
        self.status.on_board = {i for i, p in enumerate(new) if p in board}
        self.status.attempted = set(self.status.on_board)
        if agent is not None:
            agent = rebuild_agent()
        return agent is not None, agent

    def _apply_zones(self, zones, agent, particles) -> list | None:
        """The zones added, when a running agent took a change (None: nothing for it to re-plan)."""
        added, removed = self._set_zones(zones)
        if agent is None or not (added or removed):
            return None
        if removed:
            agent.reset_planner()
        agent.guide.on_zones(added, particles)
        return added

    def _set_zones(self, zones) -> tuple[list, list]:
        """The world's zones made the upload's: (the zones added, the names deactivated)."""
        incoming = {zone_key(z): z for z in zones}
        added, removed = [], []
        for key, z in incoming.items():
            if key not in self.zone_keys:
                name = f"{z.name} v{len(self.zone_keys) + 1}"
                zone = replace(z, name=name)
                self.world.zones.add(zone, active=True)
                self.zone_keys[key] = name
                added.append(zone)
        for key, name in list(self.zone_keys.items()):
            if key not in incoming:
                self.world.zones.set_active(name, False)
                del self.zone_keys[key]
                removed.append(name)
        return added, removed

    def _set_ceiling(self, ceiling_m: float, agent, belief, particles) -> bool:
        """True when a running agent must re-plan."""
        self.ceiling = ceiling_m
        if belief is not None:
            belief.set_ceiling(self.ceiling)
        if agent is None:
            return False
        agent.guide.on_ceiling(self.ceiling, particles)
        return True

    # ----- what the advice and the summary read --------------------------------------------------
    def victim_target_id(self, victim: int) -> int:
        """The mission item seq of the victim (its index when the upload had none)."""
        v = self.world.victims[victim]
        return self.victim_seqs.get((v.lat, v.lon), victim)

    def zone_names(self) -> list[str]:
        return sorted(self.zone_keys.values())
