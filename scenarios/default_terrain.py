"""The embedded default terrain: the real coastline with a synthetic relief of Cap Corse's structure.

NOT the real relief. It exists so the product runs with no data file: the coastline is real (GSHHG
data shipped inside the roaring-landmask wheel) and the relief imitates the area's structure -- a
north-south ridge of 900-1,300 m between Saint-Florent and Bastia with three passes (about 430 m in
the south, 640 m on the direct line, 760 m in the north), so that a 600-900 m cloud ceiling forces a
choice of route. It is generated deterministically from a seed. Point the program at a real terrain
with a scenario's `terrain.source`, `--terrain FILE` or `SM2P_TERRAIN`.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from scenarios.cache import cache_dir, load_npz, save_npz_atomic
from scenarios.geodesy import LocalFrame, MapBounds
from scenarios.terrain import Raster, Terrain


GENERATOR_VERSION = 1  # bump when `relief` changes, so cached rasters are rebuilt


@dataclass(frozen=True)
class ReliefParams:
    """Shape of the synthetic ridge (local metres, relative to the map centre near 42.70 N 9.39 E)."""

    cell_m: float = 50.0
    crest_m: float = 1150.0          # mean crest height
    crest_swing_m: float = 150.0     # crest varies within crest +- swing: 1,000-1,300 m
    width_m: float = 1700.0          # Gaussian half-width of the ridge across its axis
    # passes: (north of the saddle, saddle height, along-ridge half-width), all metres
    passes: tuple[tuple[float, float, float], ...] = ((-6500.0, 430.0, 1400.0), (1800.0, 640.0, 1100.0),
                                                      (5600.0, 760.0, 1000.0))
    hills_m: float = 140.0           # rolling hills of the Nebbio and the east coast
    noise_m: float = 45.0            # small-scale roughness
    coast_taper_m: float = 900.0     # relief rises from 0 at the shore over this distance
    sea_depth_m: float = -5.0        # the sea reads slightly below 0, like the real mesh


def ridge_axis_east(north: np.ndarray) -> np.ndarray:
    """East coordinate of the ridge crest: through Serra di Pigno, bending east to the south, toward
    Monte Stello to the north (the real ridge's course, roughly)."""
    return np.where(north >= -830.0, 1000.0 + (north + 830.0) * 0.1425, 1000.0 + (-830.0 - north) * 0.5)


def _plane_waves(n, e, rng, count, wl_min, wl_max):
    out = np.zeros_like(n)
    for _ in range(count):
        wl = rng.uniform(wl_min, wl_max)
        ang = rng.uniform(0, np.pi)
        ph = rng.uniform(0, 2 * np.pi)
        out += (wl / wl_max) * np.sin(2 * np.pi * (n * np.cos(ang) + e * np.sin(ang)) / wl + ph)
    return out / np.sqrt(count)


def relief(north: np.ndarray, east: np.ndarray, land: np.ndarray, p: ReliefParams, seed: int) -> np.ndarray:
    """Elevation on a grid (2-D arrays), before it is written as a raster."""
    # Imported here: scipy.ndimage costs a third of a second, and a run reads the raster from the cache.
    from scipy.ndimage import distance_transform_edt, gaussian_filter

    rng = np.random.default_rng(seed)
    along = north
    crest = p.crest_m + p.crest_swing_m * np.sin(2 * np.pi * along / 9000.0 + rng.uniform(0, 2 * np.pi))
    for pn, saddle, half in p.passes:
        dip = np.exp(-(((along - pn) / half) ** 2))
        crest = crest * (1 - dip) + saddle * dip
    across = east - ridge_axis_east(north)
    ridge = crest * np.exp(-((across / p.width_m) ** 2))
    hills = p.hills_m * (0.5 + 0.5 * _plane_waves(north, east, rng, 12, 2500.0, 7000.0))
    noise = p.noise_m * _plane_waves(north, east, rng, 24, 300.0, 1500.0)
    z = np.maximum(ridge, hills) + 0.3 * np.minimum(ridge, hills) + noise
    # Distance inland from the real shore: the relief rises smoothly from the sea.
    dist = distance_transform_edt(land) * p.cell_m
    taper = np.clip(dist / p.coast_taper_m, 0.0, 1.0)
    taper = taper * taper * (3 - 2 * taper)
    z = np.maximum(z, 5.0) * taper
    z = gaussian_filter(z, sigma=1.0)
    return np.where(land, np.maximum(z, 1.0), p.sea_depth_m)


def _land_mask_here(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    import roaring_landmask

    mask = roaring_landmask.RoaringLandmask.new()
    return np.asarray(mask.contains_many(np.ascontiguousarray(lon), np.ascontiguousarray(lat)), dtype=bool)


def _land_mask(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """GSHHG land/sea at each point; the mask takes ~8 s to load, so callers cache what they derive.

    Loaded in a child process: roaring_landmask holds the GIL for those seconds (measured 10 s on a
    loaded 2-core machine), which would silence every other thread of this one -- the companion's
    link thread heartbeats while its world is built from a cold cache."""
    import subprocess
    import sys
    import tempfile

    code = ("import sys, numpy as np, roaring_landmask as r; d = sys.argv[1]; m = r.RoaringLandmask.new(); "
            "np.save(d + '/land.npy', np.asarray(m.contains_many(np.load(d + '/lon.npy'), np.load(d + '/lat.npy')), "
            "dtype=bool))")
    with tempfile.TemporaryDirectory(prefix="sm2p-landmask-") as d:
        np.save(f"{d}/lat.npy", np.ascontiguousarray(lat, dtype=np.float64))
        np.save(f"{d}/lon.npy", np.ascontiguousarray(lon, dtype=np.float64))
        try:
            subprocess.run([sys.executable, "-c", code, d], check=True, capture_output=True, timeout=600)
            return np.load(f"{d}/land.npy")
        except (OSError, subprocess.SubprocessError):
            return _land_mask_here(lat, lon)     # no child process here: the same answer, in this one


def default_terrain(frame: LocalFrame, bounds: MapBounds, seed: int = 7, params: ReliefParams | None = None,
                    use_cache: bool = True) -> Terrain:
    p = params or ReliefParams()
    key = hashlib.sha256(repr((GENERATOR_VERSION, frame.lat0, frame.lon0, bounds, seed, p)).encode()).hexdigest()[:16]
    entry = cache_dir() / f"default_terrain_{key}.npz" if use_cache else None
    cached = load_npz(entry) if entry else None
    if cached is not None and {"z", "origin"} <= cached.keys():
        n0, e0, cell = (float(v) for v in cached["origin"])
        return Terrain(Raster(n0, e0, cell, cached["z"]), source=_describe(seed))
    n_min, n_max, e_min, e_max = frame.local_extent(bounds)
    cell = p.cell_m
    n0, e0 = np.floor(n_min / cell) * cell, np.floor(e_min / cell) * cell
    rows = int(np.ceil((n_max - n0) / cell)) + 1
    cols = int(np.ceil((e_max - e0) / cell)) + 1
    nn, ee = np.meshgrid(n0 + np.arange(rows) * cell, e0 + np.arange(cols) * cell, indexing="ij")
    lat, lon = frame.to_geodetic(nn.ravel(), ee.ravel())
    land = _land_mask(lat, lon).reshape(rows, cols)
    z = relief(nn, ee, land, p, seed)
    if entry:
        save_npz_atomic(entry, z=z, origin=np.array([n0, e0, cell]))
    return Terrain(Raster(float(n0), float(e0), cell, z), source=_describe(seed))


def _describe(seed: int) -> str:
    return f"embedded default (seed {seed}; real coastline, synthetic relief -- not the real terrain)"
