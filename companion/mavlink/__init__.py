"""The SM2P MAVLink dialect (sm2p.xml: common.xml plus the project's messages) and a connection helper.

    from companion import mavlink as dialect
    mav = dialect.mavlink()          # the generated pymavlink module (MAVLink 2)
    conn = dialect.connection("udpin:127.0.0.1:14550", source_system=1, source_component=191)
    conn.mav.sm2p_advice_send(...)

Messages (ids in the project's private range 27700-27799; fields and units documented in sm2p.xml):
  27700 SM2P_ADVICE         companion -> everyone, once per 5 s step
  27701 SM2P_CLOUD_CEILING  mission control -> everyone, at start, on change, every 12 steps
  27702 SM2P_PILOT_REPORT   SITL autopilot -> everyone, once per step (simulation only)
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from types import ModuleType

from companion.mavlink.errors import DialectError, InputError

XML_PATH = Path(__file__).with_name("sm2p.xml")

MSG_ID_ADVICE = 27700
MSG_ID_CLOUD_CEILING = 27701
MSG_ID_PILOT_REPORT = 27702
PRIVATE_ID_RANGE = range(27700, 27800)

__all__ = ["mavlink", "connection", "XML_PATH", "DialectError", "InputError", "MSG_ID_ADVICE", "MSG_ID_CLOUD_CEILING",
           "MSG_ID_PILOT_REPORT", "PRIVATE_ID_RANGE"]


@lru_cache(maxsize=1)
def mavlink() -> ModuleType:
    """The generated dialect module (generated into the cache on first use, then imported)."""
    from companion.mavlink.generate import load

    return load()


def connection(url: str, source_system: int = 255, source_component: int = 0, **kwargs):
    """A pymavlink `mavutil` connection (any URL mavutil accepts) that encodes and decodes this dialect.

    mavutil picks its dialect through a process-wide setting; instead of changing it, the connection's
    MAVLink object is replaced by one of this dialect, pinned to MAVLink 2 so that mavutil's automatic
    protocol switch (which would rebuild it from the global dialect) never fires.
    """
    from pymavlink import mavutil

    mod = mavlink()
    conn = mavutil.mavlink_connection(url, source_system=source_system, source_component=source_component,
                                      **kwargs)
    callback = (conn.mav.callback, conn.mav.callback_args, conn.mav.callback_kwargs)
    conn.mav = mod.MAVLink(conn, srcSystem=source_system, srcComponent=source_component, use_native=False)
    conn.mav.robust_parsing = True
    conn.mav.callback, conn.mav.callback_args, conn.mav.callback_kwargs = callback
    conn.WIRE_PROTOCOL_VERSION = "2.0"
    conn.first_byte = False
    return conn
