"""Where scenario 2's zone appears: one rule for the model's closed loop and the SITL's mission control.

A "block_current_leg" zone is a circle of the event's radius centred on the aircraft's track, at
radius + lead ahead of it, lead = max(1,200 m, 4 steps of flight at the ground speed). The aircraft is
outside it when it appears, meets it within a few steps if it keeps its course, and can still turn
away: at 60 m/s and 4 deg/s its turn radius is 860 m, and missing a 600 m circle dead ahead needs its
centre sqrt(600^2 + 2 * 600 * 860) = 1,180 m away, plus the step a companion may take to hear of it.
(With 500 m ahead on the current roadmap edge, 3 of 4 roadmap-guided runs entered the zone; with
300 m, 2 of 4 companion flights did.) "Track" is the direction of motion: mission control does not
know the companion's plan, and a roadmap edge can be far shorter than the lead.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class BlockingLead:
    min_lead_m: float = 1200.0
    lead_steps: float = 4.0


def blocking_circle_centre(north: float, east: float, track_rad: float, speed_mps: float, radius_m: float,
                           dt_s: float, lead: BlockingLead = BlockingLead()) -> tuple[float, float]:
    """The centre (north, east) of the blocking circle ahead of an aircraft at (north, east)."""
    d = radius_m + max(lead.min_lead_m, lead.lead_steps * dt_s * max(speed_mps, 0.0))
    return north + d * math.cos(track_rad), east + d * math.sin(track_rad)
