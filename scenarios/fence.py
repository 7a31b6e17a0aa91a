"""A geofence, as the world's no-fly zones.

The MAVLink layer decodes a fence plan into shapes in latitude and longitude (`FenceShape`: kind,
exclusion, points, radius_m); this module, on the world-model side, turns their exclusion areas into
`NoFlyZone`s of the scenario's local frame. The SITL applies an uploaded fence to its world with it, and
the companion to its belief's world.
"""
from __future__ import annotations

import numpy as np

from scenarios.no_fly import NoFlyZone


def fence_zones(shapes, frame) -> list[NoFlyZone]:
    """The exclusion areas of a decoded fence as no-fly zones of the local frame (all altitudes: fence
    items carry none), named "fence circle k" / "fence polygon k" in upload order."""
    zones = []
    for k, shape in enumerate([s for s in shapes if s.exclusion], start=1):
        n, e = frame.to_local([p[0] for p in shape.points], [p[1] for p in shape.points])
        n, e = np.atleast_1d(n), np.atleast_1d(e)
        if shape.kind == "circle":
            zones.append(NoFlyZone(f"fence circle {k}", centre=(float(n[0]), float(e[0])), radius=shape.radius_m))
        else:
            zones.append(NoFlyZone(f"fence polygon {k}", outline=tuple(zip(n.tolist(), e.tolist()))))
    return zones
