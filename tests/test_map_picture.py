"""The map picture (scenarios/map_picture.py) and its command `sm2p map` (planners/map_command.py)."""
from __future__ import annotations

import struct
import sys

import numpy as np
import pytest
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.path import Path as MplPath

from companion.cli import main
from scenarios.map_picture import DisplayGrid, MapStyle, display_grid, draw_map, shaded_relief, write_map
from scenarios.no_fly import NoFlyZone
from scenarios.world import load_world


def png_size(path) -> tuple[int, int]:
    data = path.read_bytes()[:24]
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG file"
    return struct.unpack(">II", data[16:24])


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def main_axes(fig: Figure):
    return next(ax for ax in fig.axes if not (ax.get_gid() or "").startswith("inset"))


def by_gid(ax, gid: str) -> list:
    return [a for a in ax.get_children() if a.get_gid() == gid]


@pytest.fixture(scope="module")
def world3():
    return load_world("3")


@pytest.fixture(scope="module")
def fig3(world3):
    return draw_map(world3)


# -- the command ----------------------------------------------------------------------------------

def test_command_writes_png_of_the_figure_size(tmp_path, capsys):
    out = tmp_path / "map1.png"
    assert main(["map", "--scenario", "1", "--out", str(out), "--dpi", "40"]) == 0
    w_in, h_in = MapStyle().figsize_in
    assert png_size(out) == (round(w_in * 40), round(h_in * 40))
    assert [p.name for p in tmp_path.iterdir()] == ["map1.png"]  # the temporary file was renamed, not left


@pytest.mark.parametrize("flags, flag", [
    (["--scenario", "9"], "--scenario"),
    (["--terrain", "{tmp}/no-such-terrain.obj"], "--terrain"),
    (["--terrain", "{tmp}"], "--terrain"),
    (["--out", "{tmp}/missing-dir/map.png"], "--out"),
    (["--out", "{tmp}/map.jpg"], "--out"),
    (["--dpi", "0"], "--dpi"),
    (["--dpi", "5000"], "--dpi"),
    (["--roadmap", "{tmp}/no-such-roadmap.npz"], "--roadmap"),
])
def test_bad_flags_exit_2_with_one_line_naming_the_flag(tmp_path, capsys, flags, flag):
    args = {"--scenario": "1", "--out": str(tmp_path / "map.png")}
    for k in range(0, len(flags), 2):
        args[flags[k]] = flags[k + 1].format(tmp=tmp_path)
    argv = ["map"] + [x for kv in args.items() for x in kv]
    assert main(argv) == 2
    line = one_line_error(capsys)
    assert line.startswith("sm2p map: error: ") and flag in line, line
    assert not (tmp_path / "map.png").exists()


def test_roadmap_without_the_planners_plot_module_is_a_user_error(tmp_path, capsys, monkeypatch):
    roadmap = tmp_path / "roadmap.npz"
    roadmap.write_bytes(b"not used")
    monkeypatch.setitem(sys.modules, "planners.roadmap.plot", None)  # makes the import fail
    out = tmp_path / "map.png"
    assert main(["map", "--scenario", "1", "--out", str(out), "--roadmap", str(roadmap), "--dpi", "20"]) == 2
    line = one_line_error(capsys)
    assert "--roadmap" in line and "planners.roadmap.plot" in line, line
    assert not out.exists()


def test_missing_required_flag_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["map", "--scenario", "1"])
    assert exc.value.code == 2
    assert "--out" in one_line_error(capsys)


def test_help_lists_the_flags(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["map", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for flag in ("--scenario", "--terrain", "--out", "--roadmap", "--dpi"):
        assert flag in text


# -- what the picture holds -------------------------------------------------------------------------

def test_victims_sites_and_announcement_labels(fig3, world3):
    ax = main_axes(fig3)
    markers = by_gid(ax, "victim")
    assert len(markers) == len(world3.victims) == 2
    xy = sorted((float(m.get_xdata()[0]), float(m.get_ydata()[0])) for m in markers)
    assert xy == sorted((v.east, v.north) for v in world3.victims)  # x = east, y = north
    labels = {v.name: by_gid(ax, f"label:{v.name}")[0].get_text() for v in world3.victims}
    assert labels["Victim #3"].endswith("announced at t = 20")
    assert "announced" not in labels["Victim #2"]  # known at the start
    goal = by_gid(ax, "goal-area")[0]
    assert goal.get_radius() == pytest.approx(world3.scenario.hospital.goal_radius_m)
    assert goal.center == pytest.approx((world3.hospital.east, world3.hospital.north))


def test_coastline_and_cloud_ceiling_contours(fig3):
    ax = main_axes(fig3)
    (coast,) = by_gid(ax, "coastline")
    (ceiling,) = by_gid(ax, "ceiling-contours")
    assert list(coast.levels) == [0.0]
    assert list(ceiling.levels) == [600.0, 900.0]
    # Both bounds are crossed on this terrain: every level has drawn line segments.
    assert all(len(p.vertices) > 10 for p in ceiling.get_paths())
    assert len(coast.get_paths()[0].vertices) > 100
    texts = {t.get_text() for t in ceiling.labelTexts}
    assert texts == {"600 m", "900 m"}


def test_landing_zones_and_each_victims_target(fig3, world3):
    ax = main_axes(fig3)
    (patch,) = by_gid(ax, "landing-zones")
    rings = int(np.sum(patch.get_path().codes == MplPath.MOVETO))
    zones = world3.landing_zones
    expected_rings = sum(len(p.interiors) + 1 for z in zones for p in getattr(z.outline, "geoms", [z.outline]))
    assert rings == expected_rings >= len(zones) > 0
    for v in world3.victims:
        target = zones.zone_for(v.north, v.east)
        (ring,) = by_gid(ax, f"touchdown:{v.name}")
        assert (ring.get_xdata()[0], ring.get_ydata()[0]) == pytest.approx(
            (target.touchdown_east_m, target.touchdown_north_m))
        (outline,) = by_gid(ax, f"target-zone:{v.name}")
        assert outline.get_path().get_extents().bounds[2] == pytest.approx(
            target.outline.bounds[2] - target.outline.bounds[0])
    insets = [a for a in fig3.axes if (a.get_gid() or "").startswith("inset:")]
    assert sorted(a.get_gid() for a in insets) == ["inset:Victim #2", "inset:Victim #3"]


def test_obstacles_by_kind(fig3, world3):
    ax = main_axes(fig3)
    (pylons,) = by_gid(ax, "obstacles:power_line")
    assert len(pylons.get_xdata()) == 4  # the scenario's power line has 4 pylons ...
    (spans,) = by_gid(ax, "power-line-spans")
    assert len(spans.get_segments()) == 3  # ... and 3 spans
    (masts,) = by_gid(ax, "obstacles:mast")
    assert len(masts.get_xdata()) == 2
    assert len(by_gid(ax, "obstacles:building")[0].get_xdata()) == 2
    assert len(by_gid(ax, "obstacles:tree")[0].get_xdata()) == 1


def test_no_fly_zones_active_and_declared():
    world = load_world("1")  # own copy: the zones are changed below
    world.zones.add(NoFlyZone("test fire", centre=(1000.0, -2000.0), radius=700.0), active=True)
    later = NoFlyZone("later zone", outline=((0.0, 0.0), (0.0, 1500.0), (1500.0, 0.0)))
    world.zones.add(later, active=False)
    world.declared_zones["later zone"] = later
    ax = main_axes(draw_map(world, style=MapStyle(max_insets=0)))
    (active,) = by_gid(ax, "no-fly:test fire")
    assert active.center == pytest.approx((-2000.0, 1000.0))  # (east, north): the outline swapped to x = east
    assert active.get_radius() == 700.0
    (pending,) = by_gid(ax, "no-fly-declared:later zone")
    assert pending.get_linestyle() == "--"
    assert pending.get_xy()[:3].tolist() == [[0.0, 0.0], [1500.0, 0.0], [0.0, 1500.0]]
    labels = {h.get_label() for h in ax.get_legend().legend_handles}
    assert {"no-fly zone (active)", "no-fly zone (declared, later)"} <= labels


def test_scenario_2_notes_the_zone_placed_at_t15():
    fig = draw_map(load_world("2"), style=MapStyle(max_insets=0))
    (notes,) = by_gid(main_axes(fig), "notes")
    text = " ".join(notes.get_text().split())
    assert "t = 15" in text and "across the current mission leg" in text


def test_relief_is_lit_from_the_north_west_and_sea_is_water():
    # A pyramid: its north-west face must be the brightest one (azimuth 315), which fails if the
    # image rows are not flipped to north-up before shading.
    n = np.linspace(-1000.0, 1000.0, 81)
    nn, ee = np.meshgrid(n, n, indexing="ij")
    z = 800.0 - 0.5 * (np.abs(nn) + np.abs(ee))
    z[(np.abs(nn) > 900) | (np.abs(ee) > 900)] = -1.0  # a moat of sea around it
    z[0, 0] = np.nan  # no data
    grid = DisplayGrid(-1000.0, -1000.0, 25.0, z)
    style = MapStyle()
    img = shaded_relief(grid, style)

    def pixel(north, east):  # image row 0 is the northern edge
        i = int(round((north - grid.n0) / grid.cell))
        j = int(round((east - grid.e0) / grid.cell))
        return img[z.shape[0] - 1 - i, j]

    brightness = {face: pixel(400 * sn, 400 * se).sum()
                  for face, (sn, se) in {"NW": (1, -1), "NE": (1, 1), "SW": (-1, -1), "SE": (-1, 1)}.items()}
    assert max(brightness, key=brightness.get) == "NW"
    assert min(brightness, key=brightness.get) == "SE"
    assert pixel(-950.0, 0.0) == pytest.approx(to_rgb(style.sea_colour))
    assert pixel(-1000.0, -1000.0) == pytest.approx(to_rgb(style.no_data_colour))


def test_write_map_failure_keeps_the_old_file(tmp_path, monkeypatch, world1):
    out = tmp_path / "map.png"
    out.write_bytes(b"old picture")

    def broken(*_a, **_k):
        raise OSError("disk full")

    monkeypatch.setattr(Figure, "savefig", broken)
    with pytest.raises(OSError):
        write_map(world1, out, dpi=20, style=MapStyle(max_insets=0))
    assert out.read_bytes() == b"old picture"
    assert [p.name for p in tmp_path.iterdir()] == ["map.png"]


@pytest.mark.real_terrain
def test_real_terrain_grid_marks_the_area_without_data(real_terrain_path):
    world = load_world("1", terrain=str(real_terrain_path))
    grid = display_grid(world.terrain, MapStyle().max_display_cells)
    assert max(grid.z.shape) <= MapStyle().max_display_cells + 1
    missing = np.isnan(grid.z)
    assert 0.0 < missing.mean() < 0.2  # the TIN does not reach every corner of its bounding box
    # Monte Stello (42.7886 N 9.4181 E): about 1,274 m on this mesh (its README).
    n, e = world.frame.to_local(42.7886, 9.4181)
    i, j = int(round((n - grid.n0) / grid.cell)), int(round((e - grid.e0) / grid.cell))
    assert np.nanmax(grid.z[i - 3:i + 4, j - 3:j + 4]) == pytest.approx(1274.0, abs=60.0)


def test_roadmap_overlay_is_drawn_and_joins_the_legend(tmp_path, capsys, monkeypatch, world1):
    import planners.roadmap.roadmap as roadmap_mod   # the project's own module: an import error must fail
    from planners.roadmap.config import RoadmapConfig
    from planners.roadmap.dense import DenseGraph
    from planners.roadmap.space import obstacles_hash

    h = world1.hospital
    positions = np.array([[*world1.start_state[:2], 300.0], [h.north, h.east, 300.0]])
    edges = np.array([[0, 1]])
    fingerprint = {"terrain_hash": world1.terrain.content_hash(), "obstacles_hash": obstacles_hash(world1.obstacles)}
    roadmap_file = roadmap_mod.Roadmap(positions, edges, np.zeros(2, dtype=np.int8), ("start", "hospital"),
                                       np.array([0, 1]), DenseGraph(positions, edges), RoadmapConfig(),
                                       fingerprint).save(tmp_path / "roadmap.npz")
    calls = []
    fake_plot = type(sys)("planners.roadmap.plot")

    def draw_roadmap(ax, roadmap, world, path=None):
        calls.append((roadmap.n_edges, world.scenario.name, path))
        p = roadmap.positions
        ax.plot(p[:, 1], p[:, 0], label="roadmap (test)", gid="roadmap-test")

    fake_plot.draw_roadmap = draw_roadmap
    monkeypatch.setitem(sys.modules, "planners.roadmap.plot", fake_plot)
    drawn = []
    real_draw_map = __import__("scenarios.map_picture", fromlist=["draw_map"]).draw_map

    def spy(world, **kw):
        fig = real_draw_map(world, **kw)
        drawn.append(fig)
        return fig

    monkeypatch.setattr("scenarios.map_picture.draw_map", spy)
    out = tmp_path / "map.png"
    assert main(["map", "--scenario", "1", "--out", str(out), "--roadmap", str(roadmap_file), "--dpi", "20"]) == 0
    # The mission path is the initial policy's route over this two-vertex roadmap: start -> hospital.
    (n_edges, name, route), = calls
    assert (n_edges, name) == (1, "scenario-1")
    assert np.allclose(route, positions[[0, 1], :2])
    assert "no mission policy" not in capsys.readouterr().err
    ax = main_axes(drawn[0])
    assert by_gid(ax, "roadmap-test")
    assert "roadmap (test)" in {t.get_text() for t in ax.get_legend().get_texts()}
    # A roadmap built for other obstacles is refused, naming the flag.
    other = tmp_path / "other.npz"
    roadmap_mod.Roadmap(positions, edges, np.zeros(2, dtype=np.int8), ("start", "hospital"), np.array([0, 1]),
                        DenseGraph(positions, edges), RoadmapConfig(),
                        {**fingerprint, "obstacles_hash": "0" * 16}).save(other)
    assert main(["map", "--scenario", "1", "--out", str(out), "--roadmap", str(other), "--dpi", "20"]) == 2
    line = one_line_error(capsys)
    assert line.startswith("sm2p map: error: --roadmap") and "obstacles" in line, line


def test_mission_path_hook_draws_north_east_as_y_x(world1):
    route = np.array([[0.0, -5000.0], [2000.0, 0.0], [4000.0, 5000.0]])  # (north, east) metres
    ax = main_axes(draw_map(world1, mission_path=route, style=MapStyle(max_insets=0)))
    (line,) = by_gid(ax, "mission-path")
    assert line.get_xdata().tolist() == [-5000.0, 0.0, 5000.0]
    assert line.get_ydata().tolist() == [0.0, 2000.0, 4000.0]
    with pytest.raises(ValueError):
        draw_map(world1, mission_path=np.zeros(3), style=MapStyle(max_insets=0))
