"""Loading a terrain from a file: a lon/lat/metre TIN in OBJ form, or an SRTM .hgt tile.

Every problem with a file (missing, truncated, malformed, off the map) is a `UserError` naming the
file, and the line where that makes sense.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from scenarios.errors import UserError
from scenarios.geodesy import LocalFrame, MapBounds
from scenarios.terrain import Raster, Terrain, rasterise_tin

# Raster cell for serving a TIN's elevations. 8 m keeps the raster within 1 m of the TIN's barycentric
# interpolation at 99.94% of area-uniform random points on the real Cap Corse mesh (10 m gives 99.92%,
# too close to the 99.9% requirement; see tests/test_terrain_real.py). Stored as float32 (34 MB for
# the 21 x 26 km map): a float32 height is exact to 0.1 mm at 1,300 m.
TIN_RASTER_CELL_M = 8.0
HGT_VOID = -32768


def parse_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices [V,3] and triangle faces [F,3] (0-based) of a Wavefront OBJ; polygons are fan-split."""
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise UserError(f"{path}: terrain file not found") from None
    except (UnicodeDecodeError, OSError) as exc:
        raise UserError(f"{path}: cannot read terrain file ({exc.__class__.__name__})") from None
    vertex_rows: list[str] = []
    faces: list[list[int]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if line.startswith("v "):
            vertex_rows.append(line[2:])
        elif line.startswith("f "):
            try:
                idx = [int(tok.split("/")[0]) for tok in line[2:].split()]
            except ValueError:
                raise UserError(f"{path}:{lineno}: malformed face line") from None
            if len(idx) < 3:
                raise UserError(f"{path}:{lineno}: a face needs at least 3 vertices")
            faces.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    if not vertex_rows or not faces:
        raise UserError(f"{path}: no vertices or no faces: not a terrain mesh (or truncated)")
    try:
        flat = np.array(" ".join(vertex_rows).split(), dtype=float)
    except ValueError:
        raise UserError(f"{path}: malformed vertex line (non-numeric value)") from None
    if flat.size != 3 * len(vertex_rows):
        raise UserError(f"{path}: malformed vertex line (each 'v' needs exactly 3 numbers)")
    vertices = flat.reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64)
    nv = len(vertices)
    f = np.where(f < 0, f + nv + 1, f) - 1  # OBJ is 1-based; negative indices count from the end
    if f.min() < 0 or f.max() >= nv:
        raise UserError(f"{path}: a face refers to a vertex that does not exist (truncated file?)")
    if not np.all(np.isfinite(vertices)):
        raise UserError(f"{path}: non-finite vertex coordinate")
    return vertices, f


def load_obj_terrain(path: Path, frame: LocalFrame, bounds: MapBounds, cell: float = TIN_RASTER_CELL_M) -> Terrain:
    """A TIN with `v LON LAT ELEVATION` vertices, rasterised in the local frame; the exact TIN is the mesh."""
    lonlat = parse_obj(path)
    vertices, faces = lonlat
    lon, lat, z = vertices[:, 0], vertices[:, 1], vertices[:, 2]
    if np.abs(lat).max() > 90 or np.abs(lon).max() > 180:
        raise UserError(f"{path}: vertices must be 'v LON LAT ELEVATION' in degrees and metres")
    inside = bounds.contains(lat, lon)
    if inside.mean() < 0.5:
        raise UserError(f"{path}: the mesh does not cover the scenario map "
                        f"({bounds.south}..{bounds.north} N, {bounds.west}..{bounds.east} E)")
    north, east = frame.to_local(lat, lon)
    n_min, n_max, e_min, e_max = north.min(), north.max(), east.min(), east.max()
    n0 = np.floor(n_min / cell) * cell
    e0 = np.floor(e_min / cell) * cell
    rows = int(np.ceil((n_max - n0) / cell)) + 1
    cols = int(np.ceil((e_max - e0) / cell)) + 1
    zr = rasterise_tin(north[faces], east[faces], z[faces], n0, e0, cell, rows, cols, 0.0).astype(np.float32)
    arrays = (np.column_stack([east, north, z]).astype(np.float64), np.asarray(faces, dtype=np.int64))
    return Terrain(Raster(float(n0), float(e0), cell, zr), source=str(path), _arrays=arrays)


_HGT_NAME = re.compile(r"^([NS])(\d{2})([EW])(\d{3})\.hgt$", re.IGNORECASE)


def load_hgt_terrain(path: Path, frame: LocalFrame, bounds: MapBounds) -> Terrain:
    """An SRTM tile (1" 3601x3601 or 3" 1201x1201, big-endian int16, voids -32768), cropped to the map.

    The tile's south-west corner comes from its standard name (e.g. N42E009.hgt). Voids are filled
    with the nearest valid sample: SRTM voids are small holes in steep terrain, and a fill that never
    invents a height outside the neighbours' range keeps collision checks conservative enough.
    """
    m = _HGT_NAME.match(path.name)
    if not m:
        raise UserError(f"{path}: an SRTM tile must be named like N42E009.hgt (the name gives its corner)")
    try:
        size_bytes = path.stat().st_size
    except FileNotFoundError:
        raise UserError(f"{path}: terrain file not found") from None
    sizes = {3601 * 3601 * 2: 3601, 1201 * 1201 * 2: 1201}
    if size_bytes not in sizes:
        raise UserError(f"{path}: {size_bytes} bytes is not an SRTM tile (3601x3601 or 1201x1201 int16): truncated?")
    n = sizes[size_bytes]
    data = np.fromfile(path, dtype=">i2").reshape(n, n).astype(np.float64)
    void = data == HGT_VOID
    if void.all():
        raise UserError(f"{path}: the tile holds only voids")
    if void.any():
        from scipy.ndimage import distance_transform_edt

        _, (ii, jj) = distance_transform_edt(void, return_indices=True)
        data = data[ii, jj]
    lat_sw = int(m.group(2)) * (1 if m.group(1).upper() == "N" else -1)
    lon_sw = int(m.group(4)) * (1 if m.group(3).upper() == "E" else -1)
    if not (lat_sw <= bounds.south and bounds.north <= lat_sw + 1 and lon_sw <= bounds.west and bounds.east <= lon_sw + 1):
        raise UserError(f"{path}: the tile does not cover the scenario map")
    step_deg = 1.0 / (n - 1)
    cell = 30.0 if n == 3601 else 90.0
    n_min, n_max, e_min, e_max = frame.local_extent(bounds)
    n0, e0 = np.floor(n_min / cell) * cell, np.floor(e_min / cell) * cell
    rows = int(np.ceil((n_max - n0) / cell)) + 1
    cols = int(np.ceil((e_max - e0) / cell)) + 1
    nn, ee = np.meshgrid(n0 + np.arange(rows) * cell, e0 + np.arange(cols) * cell, indexing="ij")
    lat, lon = frame.to_geodetic(nn.ravel(), ee.ravel())
    # Row 0 of an .hgt tile is its northern edge.
    fi = (lat_sw + 1 - lat) / step_deg
    fj = (lon - lon_sw) / step_deg
    from scipy.ndimage import map_coordinates

    z = map_coordinates(data, [fi, fj], order=1, mode="nearest").reshape(rows, cols)
    return Terrain(Raster(float(n0), float(e0), cell, z), source=str(path))


def load_terrain_file(path: str | os.PathLike, frame: LocalFrame, bounds: MapBounds) -> Terrain:
    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: terrain file not found")
    if p.is_dir():
        raise UserError(f"{p}: is a directory, not a terrain file")
    suffix = p.suffix.lower()
    if suffix == ".obj":
        return load_obj_terrain(p, frame, bounds)
    if suffix == ".hgt":
        return load_hgt_terrain(p, frame, bounds)
    raise UserError(f"{p}: unknown terrain format '{suffix}' (expected .obj TIN or .hgt SRTM tile)")
