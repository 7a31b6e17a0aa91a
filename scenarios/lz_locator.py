"""Which landing zone (if any) is under each of many points: a uniform grid of triangle lists, compiled.

The landing POMDP asks "is this particle over the target zone?" for every particle of every simulated
step, so the test must be cheap and callable from numba code. A zone is exactly the union of its
terrain triangles, so point-in-zone is point-in-any-of-its-triangles: each grid cell lists the
triangles whose bounding box overlaps it, and a query tests only those few. The answer is exact
(points on a triangle edge count as inside), unlike a raster mask that is wrong within a cell of the
boundary.

Coordinates here are the mesh's: x = east, y = north (metres). The public wrappers take (north, east)
like the rest of the project.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

# A cell is sized from the median triangle so that a cell lists a handful of triangles; the cap keeps a
# map-wide locator of large triangles small in memory (cells, not triangles, dominate it).
MAX_GRID_CELLS = 2_000_000


@dataclass(frozen=True)
class LocatorArrays:
    """Everything `locate_zone_ids` needs, as plain arrays (pass them into your own @njit code)."""

    x0: float  # east of the grid's lower-left corner (m)
    y0: float  # north of the grid's lower-left corner (m)
    cell: float  # cell side (m)
    nx: int  # cells along east
    ny: int  # cells along north
    cell_start: np.ndarray  # int64 [nx*ny + 1]: CSR offsets into cell_triangles, cell id = iy*nx + ix
    cell_triangles: np.ndarray  # int32 [...]: rows of tri_xy
    tri_xy: np.ndarray  # float64 [T, 3, 2]: projected triangle corners (east, north)
    tri_zone: np.ndarray  # int32 [T]: zone id of each row


@njit(cache=True, inline="always")
def row_at(px, py, x0, y0, inv, nx, ny, cell_start, cell_triangles, tri_xy):
    """Row of tri_xy holding (east=px, north=py), or -1. Closed triangles: edges count as inside."""
    fx = (px - x0) * inv
    fy = (py - y0) * inv
    if not (fx >= 0.0 and fy >= 0.0 and fx <= nx and fy <= ny):  # also rejects NaN
        return -1
    ix = min(int(fx), nx - 1)
    iy = min(int(fy), ny - 1)
    c = iy * nx + ix
    for s in range(cell_start[c], cell_start[c + 1]):
        t = cell_triangles[s]
        ax, ay = tri_xy[t, 0, 0], tri_xy[t, 0, 1]
        bx, by = tri_xy[t, 1, 0], tri_xy[t, 1, 1]
        cx, cy = tri_xy[t, 2, 0], tri_xy[t, 2, 1]
        # Signs of the three edge cross products agree (or vanish) exactly when the point is inside,
        # whatever the triangle's orientation.
        d1 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
        d2 = (cx - bx) * (py - by) - (cy - by) * (px - bx)
        d3 = (ax - cx) * (py - cy) - (ay - cy) * (px - cx)
        has_neg = d1 < 0.0 or d2 < 0.0 or d3 < 0.0
        has_pos = d1 > 0.0 or d2 > 0.0 or d3 > 0.0
        if not (has_neg and has_pos):
            return t
    return -1


@njit(cache=True)
def locate_rows(x0, y0, cell, nx, ny, cell_start, cell_triangles, tri_xy, north, east, out):
    """out[k] = row of tri_xy under (north[k], east[k]), or -1."""
    inv = 1.0 / cell
    for k in range(north.shape[0]):
        out[k] = row_at(east[k], north[k], x0, y0, inv, nx, ny, cell_start, cell_triangles, tri_xy)


@njit(cache=True)
def locate_zone_ids(x0, y0, cell, nx, ny, cell_start, cell_triangles, tri_xy, tri_zone, north, east, out):
    """out[k] = id of the zone holding (north[k], east[k]), or -1."""
    inv = 1.0 / cell
    for k in range(north.shape[0]):
        t = row_at(east[k], north[k], x0, y0, inv, nx, ny, cell_start, cell_triangles, tri_xy)
        out[k] = -1 if t < 0 else tri_zone[t]


def build_locator(tri_xy: np.ndarray, tri_zone: np.ndarray, cell: float | None = None) -> LocatorArrays:
    """Grid the triangles [T,3,2] (east, north) of one or many zones; vectorised, no per-triangle loop."""
    tri_xy = np.ascontiguousarray(tri_xy, dtype=np.float64)
    tri_zone = np.ascontiguousarray(tri_zone, dtype=np.int32)
    if tri_xy.ndim != 3 or tri_xy.shape[1:] != (3, 2) or len(tri_xy) != len(tri_zone):
        raise ValueError("tri_xy must be [T,3,2] and tri_zone [T]")
    if len(tri_xy) == 0:
        return LocatorArrays(0.0, 0.0, 1.0, 1, 1, np.zeros(2, np.int64), np.zeros(0, np.int32), tri_xy, tri_zone)
    lo = tri_xy.min(axis=1)  # [T,2]
    hi = tri_xy.max(axis=1)
    x0, y0 = lo.min(axis=0)
    x1, y1 = hi.max(axis=0)
    width, height = max(x1 - x0, 1e-6), max(y1 - y0, 1e-6)
    if cell is None:
        cell = float(np.median(np.max(hi - lo, axis=1)))
    cell = max(cell, np.sqrt(width * height / MAX_GRID_CELLS), 1e-3)
    nx = max(int(np.ceil(width / cell)), 1)
    ny = max(int(np.ceil(height / cell)), 1)
    ix0 = np.clip(np.floor((lo[:, 0] - x0) / cell).astype(np.int64), 0, nx - 1)
    ix1 = np.clip(np.floor((hi[:, 0] - x0) / cell).astype(np.int64), 0, nx - 1)
    iy0 = np.clip(np.floor((lo[:, 1] - y0) / cell).astype(np.int64), 0, ny - 1)
    iy1 = np.clip(np.floor((hi[:, 1] - y0) / cell).astype(np.int64), 0, ny - 1)
    wx = ix1 - ix0 + 1
    wy = iy1 - iy0 + 1
    per_tri = wx * wy
    # Expand each triangle's cell rectangle into (cell id, triangle) pairs with index arithmetic.
    tri_of_pair = np.repeat(np.arange(len(tri_xy), dtype=np.int64), per_tri)
    first = np.cumsum(per_tri) - per_tri
    local = np.arange(per_tri.sum(), dtype=np.int64) - np.repeat(first, per_tri)
    wx_p = wx[tri_of_pair]
    cx = ix0[tri_of_pair] + local % wx_p
    cy = iy0[tri_of_pair] + local // wx_p
    cell_id = cy * nx + cx
    order = np.argsort(cell_id, kind="stable")
    cell_triangles = tri_of_pair[order].astype(np.int32)
    counts = np.bincount(cell_id, minlength=nx * ny)
    cell_start = np.zeros(nx * ny + 1, dtype=np.int64)
    np.cumsum(counts, out=cell_start[1:])
    return LocatorArrays(float(x0), float(y0), float(cell), nx, ny, cell_start, cell_triangles, tri_xy, tri_zone)


@dataclass(frozen=True)
class ZoneLocator:
    """Point-in-zone queries for a batch of (north, east) positions over one zone or many."""

    arrays: LocatorArrays

    def zone_ids(self, north, east) -> np.ndarray:
        """Zone id under each point, -1 where there is none. Same shape as the inputs."""
        n = np.ascontiguousarray(np.atleast_1d(north), dtype=np.float64).ravel()
        e = np.ascontiguousarray(np.atleast_1d(east), dtype=np.float64).ravel()
        if n.shape != e.shape:
            raise ValueError("north and east must have the same shape")
        out = np.empty(n.shape[0], dtype=np.int32)
        a = self.arrays
        locate_zone_ids(a.x0, a.y0, a.cell, a.nx, a.ny, a.cell_start, a.cell_triangles, a.tri_xy, a.tri_zone,
                        n, e, out)
        return out.reshape(np.shape(north))

    def contains(self, north, east) -> np.ndarray:
        """True where the point is over one of this locator's zones."""
        return self.zone_ids(north, east) >= 0
