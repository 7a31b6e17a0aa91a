import numpy as np
import pytest

from scenarios.default_terrain import ReliefParams, default_terrain, ridge_axis_east
from scenarios.errors import UserError
from scenarios.geodesy import CAP_CORSE, LocalFrame, MapBounds
from scenarios.terrain_sources import load_obj_terrain, load_terrain_file, parse_obj

FRAME = LocalFrame.for_bounds(CAP_CORSE)


def _write_plane_obj(path, slope_east=0.1, n=12):
    """A lon/lat TIN of the plane z = 100 + slope * east_metres over the whole map."""
    lats = np.linspace(CAP_CORSE.south - 0.01, CAP_CORSE.north + 0.01, n)
    lons = np.linspace(CAP_CORSE.west - 0.01, CAP_CORSE.east + 0.01, n)
    lines = []
    for la in lats:
        for lo in lons:
            _, e = FRAME.to_local(la, lo)
            lines.append(f"v {lo} {la} {100 + slope_east * float(e)}")
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j + 1
            lines.append(f"f {a} {a + 1} {a + n + 1}")
            lines.append(f"f {a} {a + n + 1} {a + n}")
    path.write_text("\n".join(lines) + "\n")


def test_obj_tin_elevation_matches_the_plane(tmp_path):
    p = tmp_path / "plane.obj"
    _write_plane_obj(p)
    t = load_obj_terrain(p, FRAME, CAP_CORSE, cell=20.0)
    rng = np.random.default_rng(0)
    n = rng.uniform(-12000, 12000, 5000)
    e = rng.uniform(-10000, 10000, 5000)
    # the lon/lat grid is not straight in the metric frame, so the TIN is a plane only up to the
    # curvature of the projection's meridians: well under a metre
    assert np.max(np.abs(t.elevation(n, e) - (100 + 0.1 * e))) < 0.5
    slope = t.slope_deg(n, e)
    assert np.allclose(slope, np.degrees(np.arctan(0.1)), atol=0.05)
    assert t.mesh().faces.shape[0] == 2 * 11 * 11


@pytest.mark.parametrize("body,needle", [
    ("v 9.3 42.7 10\nv 9.4 42.7 10\n", "no vertices or no faces"),
    ("v 9.3 42.7 10\nv 9.4 42.7\nv 9.4 42.8 3\nf 1 2 3\n", "exactly 3 numbers"),
    ("v 9.3 42.7 10\nv 9.4 42.7 abc\nv 9.4 42.8 3\nf 1 2 3\n", "non-numeric"),
    ("v 9.3 42.7 10\nv 9.4 42.7 1\nv 9.4 42.8 3\nf 1 2 9\n", "does not exist"),
    ("v 9.3 42.7 10\nv 9.4 42.7 1\nv 9.4 42.8 3\nf 1 x 3\n", "malformed face"),
    ("v 9.3 42.7 10\nv 9.4 42.7 1\nv 9.4 42.8 3\nf 1 2\n", "at least 3"),
])
def test_malformed_obj_is_a_clear_error(tmp_path, body, needle):
    p = tmp_path / "bad.obj"
    p.write_text(body)
    with pytest.raises(UserError, match=needle) as exc:
        parse_obj(p)
    assert str(p) in str(exc.value)


def test_truncated_obj_is_an_error(tmp_path):
    p = tmp_path / "plane.obj"
    _write_plane_obj(p)
    text = p.read_text()
    cut = tmp_path / "cut.obj"
    # cut the file inside the vertex block: faces then refer to vertices that never came
    cut.write_text(text[: len(text) // 4] + "\nf 1 2 140\n")
    with pytest.raises(UserError, match="does not exist|exactly 3"):
        load_terrain_file(cut, FRAME, CAP_CORSE)


def test_missing_and_unknown_files(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_terrain_file(tmp_path / "nope.obj", FRAME, CAP_CORSE)
    other = tmp_path / "terrain.tif"
    other.write_bytes(b"II*\x00")
    with pytest.raises(UserError, match="unknown terrain format"):
        load_terrain_file(other, FRAME, CAP_CORSE)


def test_obj_not_covering_the_map(tmp_path):
    p = tmp_path / "elsewhere.obj"
    p.write_text("v 2.0 48.0 10\nv 2.1 48.0 10\nv 2.1 48.1 10\nf 1 2 3\n")
    with pytest.raises(UserError, match="does not cover"):
        load_terrain_file(p, FRAME, CAP_CORSE)


def _write_hgt(path, n=1201, void_block=True):
    """A 3" tile N42E009 whose height is 1000 * (lat - 42) + 100 * (lon - 9) (row 0 = north edge)."""
    lat = 43.0 - np.arange(n) / (n - 1)
    lon = 9.0 + np.arange(n) / (n - 1)
    z = (1000 * (lat[:, None] - 42.0) + 100 * (lon[None, :] - 9.0)).round().astype(">i2")
    if void_block:
        z[300:303, 400:403] = -32768
    z.tofile(path)
    return z


def test_hgt_tile_values_orientation_and_voids(tmp_path):
    p = tmp_path / "N42E009.hgt"
    _write_hgt(p)
    t = load_terrain_file(p, FRAME, CAP_CORSE)
    lat = np.array([42.6, 42.7, 42.8])
    lon = np.array([9.3, 9.4, 9.45])
    n, e = FRAME.to_local(lat, lon)
    expect = 1000 * (lat - 42.0) + 100 * (lon - 9.0)
    assert np.max(np.abs(t.elevation(n, e) - expect)) < 1.5
    assert t.raster.z.min() > -1000  # voids filled, not -32768


def test_hgt_errors(tmp_path):
    p = tmp_path / "N42E009.hgt"
    _write_hgt(p)
    short = tmp_path / "S10W020.hgt"
    short.write_bytes(p.read_bytes()[:-2])
    with pytest.raises(UserError, match="truncated"):
        load_terrain_file(short, FRAME, CAP_CORSE)
    wrong = tmp_path / "N50E009.hgt"
    wrong.write_bytes(p.read_bytes())
    with pytest.raises(UserError, match="does not cover"):
        load_terrain_file(wrong, FRAME, CAP_CORSE)
    badname = tmp_path / "tile.hgt"
    badname.write_bytes(p.read_bytes())
    with pytest.raises(UserError, match="named like"):
        load_terrain_file(badname, FRAME, CAP_CORSE)


@pytest.fixture(scope="module")
def embedded():
    return default_terrain(FRAME, CAP_CORSE, seed=7)


@pytest.mark.slow
def test_embedded_terrain_is_deterministic(embedded):
    again = default_terrain(FRAME, CAP_CORSE, seed=7, use_cache=False)
    assert np.array_equal(embedded.raster.z, again.raster.z)
    other = default_terrain(FRAME, CAP_CORSE, seed=8, use_cache=False)
    assert not np.array_equal(embedded.raster.z, other.raster.z)


def test_embedded_terrain_has_a_ridge_with_passes_that_make_the_ceiling_matter(embedded):
    north = np.arange(-9000.0, 11000.0, 50.0)
    crest = np.array([embedded.elevation(np.full(121, n), ridge_axis_east(np.array([n])) + np.linspace(-3000, 3000, 121)).max()
                      for n in north])
    land = crest > 50
    assert 900 <= crest[land].max() <= 1400  # a ridge of roughly 900-1,300 m
    # The crest line separates west from east; its low points are the passes.
    between = (north > -8000) & (north < 8000)
    assert crest[between].min() < 600            # one pass under the lowest ceiling ...
    direct = (north > 0) & (north < 4000)
    assert 600 < crest[direct].min() < 900       # ... and the direct pass is only open to a high ceiling
    assert (crest[between] > 900).mean() > 0.4   # most of the ridge is above the highest ceiling


def test_embedded_coastline_is_real(embedded):
    # Saint-Florent's shore is land, the gulf west of it is sea, the Tyrrhenian east of Bastia is sea.
    pts = {"start": (42.68, 9.302, True), "gulf": (42.72, 9.28, False), "east sea": (42.70, 9.50, False),
           "Monte Stello": (42.7886, 9.4181, True)}
    for name, (lat, lon, is_land) in pts.items():
        n, e = FRAME.to_local(lat, lon)
        assert (float(embedded.elevation(n, e)) > 0) == is_land, name
    assert embedded.source.startswith("embedded default")


@pytest.mark.slow
def test_relief_params_change_the_terrain():
    low = default_terrain(FRAME, CAP_CORSE, seed=7, params=ReliefParams(crest_m=700.0, crest_swing_m=50.0),
                          use_cache=False)
    assert low.raster.z.max() < 1000


def test_real_tin_raster_agrees_with_barycentric_interpolation(real_terrain_path):
    t = load_terrain_file(real_terrain_path, FRAME, CAP_CORSE)
    m = t.mesh()
    rng = np.random.default_rng(0)
    tri = m.vertices[m.faces]
    area = m.area_faces
    k = rng.choice(len(area), 100000, p=area / area.sum())
    u = rng.random((100000, 2))
    flip = u.sum(1) > 1
    u[flip] = 1 - u[flip]
    w = np.column_stack([1 - u.sum(1), u])
    p = (tri[k] * w[:, :, None]).sum(1)  # area-uniform random points and their exact TIN height
    err = np.abs(t.elevation(p[:, 1], p[:, 0]) - p[:, 2])
    assert (err <= 1.0).mean() >= 0.999


def test_real_terrain_spot_checks(real_terrain_path):
    t = load_terrain_file(real_terrain_path, FRAME, CAP_CORSE)
    for lat, lon, lo, hi in [(42.7886, 9.4181, 1150, 1310), (42.695, 9.400, 900, 970), (42.667617, 9.392734, 200, 280)]:
        n, e = FRAME.to_local(lat, lon)
        assert lo <= float(t.elevation(n, e)) <= hi
