"""The vehicle's system id: latched from the first autopilot HEARTBEAT (a component that is not a
ground station, an onboard computer or another companion), or only from the system `config.system`
pins when it is set."""
from __future__ import annotations

from companion.mavlink.enums import MAV_AUTOPILOT_INVALID, MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER


def is_autopilot_heartbeat(msg) -> bool:
    """A vehicle's autopilot, not a ground station, an onboard computer or another companion."""
    return msg.type not in (MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER) and msg.autopilot != MAV_AUTOPILOT_INVALID


class SystemLatch:
    def __init__(self, config) -> None:
        self.config = config                            # a LinkConfig: `system` pins the vehicle
        self.autopilot: tuple[int, int] | None = None   # (system, component) once latched

    @property
    def latched(self) -> bool:
        return self.autopilot is not None

    def offer(self, msg) -> bool:
        """A HEARTBEAT: latch onto its sender if it is the autopilot wanted (True when it latched)."""
        if not is_autopilot_heartbeat(msg):
            return False
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if self.config.system is not None and sysid != self.config.system:
            return False
        self.autopilot = (sysid, compid)
        return True

    def is_autopilot(self, msg) -> bool:
        """The message comes from the latched autopilot itself (its system and component)."""
        return msg.get_srcSystem() == self.autopilot[0] and msg.get_srcComponent() == self.autopilot[1]
