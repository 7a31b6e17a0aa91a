"""One terrain interface for everyone: vectorised elevation and slope, the triangle mesh, a content hash.

Elevations are served from a regular raster in the local metric frame (bilinear, compiled) because the
hot loops (collision of particle batches, rollouts) need O(1) lookups inside numba code. A TIN source is
rasterised at a resolution fine enough that the raster agrees with barycentric interpolation on the
TIN within 1 m at 99.9% of points (tested), while the exact TIN is kept for the mesh (landing zones,
fcl). Heights are metres above mean sea level; the sea surface (elevation <= 0) is the floor for
collision.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from scenarios.jit import FASTMATH

if TYPE_CHECKING:   # trimesh (and the scipy.spatial it imports) costs half a second: only where a mesh is built
    import trimesh


@dataclass(frozen=True)
class Raster:
    """Elevation samples z[i, j] at north = n0 + i*cell, east = e0 + j*cell (metres)."""

    n0: float
    e0: float
    cell: float
    z: np.ndarray  # float32 or float64 [rows, cols]

    @property
    def extent(self) -> tuple[float, float, float, float]:
        rows, cols = self.z.shape
        return self.n0, self.n0 + (rows - 1) * self.cell, self.e0, self.e0 + (cols - 1) * self.cell


@njit(cache=True, fastmath=FASTMATH, inline="always")
def raster_cell(z, n0, e0, inv, north, east):
    """The raster cell (i, j) holding a point and its fractional offsets (di, dj) in it; a point off
    the raster is clamped to the nearest edge cell. `inv` is 1 / cell."""
    rows, cols = z.shape
    fi = min(max((north - n0) * inv, 0.0), rows - 1.000001)
    fj = min(max((east - e0) * inv, 0.0), cols - 1.000001)
    i = int(fi)
    j = int(fj)
    return i, j, fi - i, fj - j


@njit(cache=True, fastmath=FASTMATH, inline="always")
def bilinear_at(z, n0, e0, cell, north, east):
    """Bilinear elevation at one point (for other compiled loops); off the raster reads the nearest edge."""
    i, j, di, dj = raster_cell(z, n0, e0, 1.0 / cell, north, east)
    a = z[i, j] * (1 - dj) + z[i, j + 1] * dj
    b = z[i + 1, j] * (1 - dj) + z[i + 1, j + 1] * dj
    return a * (1 - di) + b * di


@njit(cache=True, fastmath=FASTMATH)
def raster_bilinear(z, n0, e0, cell, north, east):
    """Bilinear elevation at many points; points off the raster read the nearest edge sample."""
    out = np.empty(north.shape[0])
    for k in range(north.shape[0]):
        out[k] = bilinear_at(z, n0, e0, cell, north[k], east[k])
    return out


@njit(cache=True, fastmath=FASTMATH)
def raster_gradient(z, n0, e0, cell, north, east):
    """d(elevation)/d(north), d(elevation)/d(east) of the bilinear surface at many points."""
    gn = np.empty(north.shape[0])
    ge = np.empty(north.shape[0])
    inv = 1.0 / cell
    for k in range(north.shape[0]):
        i, j, di, dj = raster_cell(z, n0, e0, inv, north[k], east[k])
        gn[k] = ((z[i + 1, j] - z[i, j]) * (1 - dj) + (z[i + 1, j + 1] - z[i, j + 1]) * dj) * inv
        ge[k] = ((z[i, j + 1] - z[i, j]) * (1 - di) + (z[i + 1, j + 1] - z[i + 1, j]) * di) * inv
    return gn, ge


@njit(cache=True)
def rasterise_tin(tri_n, tri_e, tri_z, n0, e0, cell, rows, cols, fill):
    """Barycentric interpolation of a TIN at every raster node (each triangle writes the nodes it covers)."""
    z = np.full((rows, cols), fill)
    for t in range(tri_n.shape[0]):
        an, bn, cn = tri_n[t, 0], tri_n[t, 1], tri_n[t, 2]
        ae, be, ce = tri_e[t, 0], tri_e[t, 1], tri_e[t, 2]
        det = (bn - an) * (ce - ae) - (cn - an) * (be - ae)
        if abs(det) < 1e-12:
            continue
        i_lo = max(int(np.ceil((min(an, bn, cn) - n0) / cell)), 0)
        i_hi = min(int(np.floor((max(an, bn, cn) - n0) / cell)), rows - 1)
        j_lo = max(int(np.ceil((min(ae, be, ce) - e0) / cell)), 0)
        j_hi = min(int(np.floor((max(ae, be, ce) - e0) / cell)), cols - 1)
        for i in range(i_lo, i_hi + 1):
            pn = n0 + i * cell
            for j in range(j_lo, j_hi + 1):
                pe = e0 + j * cell
                w1 = ((pn - an) * (ce - ae) - (cn - an) * (pe - ae)) / det
                w2 = ((bn - an) * (pe - ae) - (pn - an) * (be - ae)) / det
                w0 = 1.0 - w1 - w2
                if w0 >= -1e-9 and w1 >= -1e-9 and w2 >= -1e-9:
                    z[i, j] = w0 * tri_z[t, 0] + w1 * tri_z[t, 1] + w2 * tri_z[t, 2]
    return z


def grid_mesh_arrays(raster: Raster, max_vertices: int = 400_000) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate a raster (two triangles per cell), decimating by an integer stride if it is huge:
    (vertices [V, 3] as east, north, up; faces [F, 3])."""
    rows, cols = raster.z.shape
    stride = 1
    while (rows // stride) * (cols // stride) > max_vertices:
        stride += 1
    z = raster.z[::stride, ::stride]
    r, c = z.shape
    north = raster.n0 + np.arange(r) * raster.cell * stride
    east = raster.e0 + np.arange(c) * raster.cell * stride
    ee, nn = np.meshgrid(east, north)
    vertices = np.column_stack([ee.ravel(), nn.ravel(), z.ravel()])
    idx = np.arange(r * c).reshape(r, c)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    d, e = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.column_stack([a, b, e]), np.column_stack([a, e, d])])
    return vertices, faces


@dataclass
class Terrain:
    """Elevation (m MSL) over the local frame; `mesh()` has x = east, y = north, z = up (metres)."""

    raster: Raster
    source: str
    _mesh: "trimesh.Trimesh | None" = field(default=None, repr=False)
    _arrays: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    _hash: str | None = field(default=None, repr=False)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(north_min, north_max, east_min, east_max) in metres."""
        return self.raster.extent

    def elevation(self, north, east) -> np.ndarray:
        n = np.ascontiguousarray(np.atleast_1d(north), dtype=np.float64).ravel()
        e = np.ascontiguousarray(np.atleast_1d(east), dtype=np.float64).ravel()
        r = self.raster
        out = raster_bilinear(r.z, r.n0, r.e0, r.cell, n, e)
        return out.reshape(np.shape(north)) if np.ndim(north) else out[0]

    def surface(self, north, east) -> np.ndarray:
        """What the aircraft can hit: the ground, or the sea surface where the ground is below it."""
        return np.maximum(self.elevation(north, east), 0.0)

    def slope_deg(self, north, east) -> np.ndarray:
        n = np.ascontiguousarray(np.atleast_1d(north), dtype=np.float64).ravel()
        e = np.ascontiguousarray(np.atleast_1d(east), dtype=np.float64).ravel()
        r = self.raster
        gn, ge = raster_gradient(r.z, r.n0, r.e0, r.cell, n, e)
        out = np.degrees(np.arctan(np.hypot(gn, ge)))
        return out.reshape(np.shape(north)) if np.ndim(north) else out[0]

    def contains(self, north, east) -> np.ndarray:
        n_min, n_max, e_min, e_max = self.extent
        north = np.asarray(north)
        east = np.asarray(east)
        return (north >= n_min) & (north <= n_max) & (east >= e_min) & (east <= e_max)

    def mesh(self) -> "trimesh.Trimesh":
        if self._mesh is None:
            import trimesh

            v, f = self.mesh_arrays()
            self._mesh = trimesh.Trimesh(vertices=v, faces=f, process=False)
        return self._mesh

    def mesh_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The mesh's (vertices, faces) without building a trimesh (the SITL's exact check, the hash)."""
        if self._arrays is None:
            if self._mesh is not None:
                self._arrays = (np.asarray(self._mesh.vertices), np.asarray(self._mesh.faces))
            else:
                self._arrays = grid_mesh_arrays(self.raster)
        return self._arrays

    def content_hash(self) -> str:
        """Hash of what the terrain *is* (the mesh and the raster), for caches and roadmap files."""
        if self._hash is None:
            h = hashlib.sha256()
            vertices, faces = self.mesh_arrays()
            h.update(np.ascontiguousarray(vertices, dtype=np.float64).tobytes())
            h.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
            h.update(np.ascontiguousarray(self.raster.z).tobytes())
            h.update(repr((self.raster.n0, self.raster.e0, self.raster.cell)).encode())
            self._hash = h.hexdigest()[:16]
        return self._hash
