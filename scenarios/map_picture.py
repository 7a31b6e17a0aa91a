"""The map picture of a scenario: hillshaded terrain, coastline, cloud-ceiling contours, mission sites,
obstacles, no-fly zones and landing zones, with scale bar, north arrow, graticule and legend.

Contract for anyone drawing onto the returned axes (the roadmap overlay, a mission path): the data
coordinates are the scenario's local frame in METRES, x = east, y = north (north up, equal aspect);
the tick labels merely show kilometres. Every layer carries a `gid` ("terrain", "coastline",
"ceiling-contours", "victim", ...) so tests and callers can find it.

matplotlib is used through `matplotlib.figure.Figure` with the Agg canvas: no pyplot, no global state,
safe to call from several threads or a long-running process.
"""
from __future__ import annotations

import math
import os
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import LightSource, LinearSegmentedColormap, Normalize, to_rgb
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, FancyArrow, Patch, PathPatch, Polygon as PolygonPatch
from matplotlib.path import Path as MplPath
from matplotlib.ticker import FuncFormatter, MultipleLocator
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

from scenarios.obstacles import Box, Capsule, Cylinder
from scenarios.terrain import rasterise_tin
from scenarios.atomic import atomic_write, ordinary_file_mode

# Land colours by height (m MSL): lowland green, maquis yellow-brown, rock, the highest summits pale.
# Kept pale and unsaturated so the coloured layers on top (landing zones, contours, zones) stand out.
LAND_COLOURS = ((0.0, "#dfe5c6"), (300.0, "#ece3b8"), (600.0, "#dcc49a"), (900.0, "#c2a283"),
                (1150.0, "#b09a8c"), (1400.0, "#f4f2ee"))


@dataclass(frozen=True)
class MapStyle:
    """How the picture looks. The defaults were tuned by looking at scenarios 1-3 on both terrains."""

    figsize_in: tuple[float, float] = (12.0, 11.0)
    # Shading is done on a display grid of at most this many cells along the longer side: finer than
    # the output's pixels gains nothing and the real TIN rasterised at 8 m would take seconds to shade.
    max_display_cells: int = 1200
    sun_azimuth_deg: float = 315.0   # the cartographic convention: light from the north-west
    sun_altitude_deg: float = 40.0
    vertical_exaggeration: float = 2.0
    sea_colour: str = "#a9cde6"
    no_data_colour: str = "#e4e4e4"
    coastline_colour: str = "#1f4e79"
    ceiling_colours: tuple[str, str] = ("#d95f02", "#7b3294")  # lower and upper cloud-ceiling bound
    landing_zone_colour: str = "#1b9e77"
    target_zone_colour: str = "#e7298a"
    no_fly_colour: str = "#d7191c"
    graticule_step_deg: float = 0.05
    scale_bar_m: float = 5000.0
    # Close-ups of each victim's target landing zone, right of the map (only when draw_map makes the
    # figure itself: on a caller's axes there is no known free space).
    max_insets: int = 3
    inset_half_width_m: float = 500.0
    inset_cells: int = 250
    inset_scale_bar_m: float = 200.0


def land_colormap() -> tuple[LinearSegmentedColormap, Normalize]:
    top = LAND_COLOURS[-1][0]
    cmap = LinearSegmentedColormap.from_list("sm2p-land", [(h / top, c) for h, c in LAND_COLOURS])
    return cmap, Normalize(0.0, top, clip=True)


@dataclass(frozen=True)
class DisplayGrid:
    """Terrain heights on the picture's grid: z[i, j] at north = n0 + i*cell, east = e0 + j*cell; NaN
    where the terrain has no data (outside the TIN)."""

    n0: float
    e0: float
    cell: float
    z: np.ndarray

    @property
    def north(self) -> np.ndarray:
        return self.n0 + np.arange(self.z.shape[0]) * self.cell

    @property
    def east(self) -> np.ndarray:
        return self.e0 + np.arange(self.z.shape[1]) * self.cell

    @property
    def image_extent(self) -> tuple[float, float, float, float]:
        """imshow extent (left, right, bottom, top): pixel centres on the grid nodes."""
        h = 0.5 * self.cell
        return (self.e0 - h, self.e0 + (self.z.shape[1] - 1) * self.cell + h,
                self.n0 - h, self.n0 + (self.z.shape[0] - 1) * self.cell + h)


def display_grid(terrain, max_cells: int, window: tuple[float, float, float, float] | None = None) -> DisplayGrid:
    """Heights from the terrain's triangle mesh (the exact TIN for a file terrain), so that places the
    TIN does not cover show as 'no data' instead of the raster's sea-level fill.

    window: (n_min, n_max, e_min, e_max) metres, default the whole terrain; at most `max_cells` cells
    along its longer side, and never finer than the terrain's own raster on the whole map (a
    window -- an inset -- may be finer: the TIN has the detail)."""
    n_min, n_max, e_min, e_max = window or terrain.extent
    cell = max(n_max - n_min, e_max - e_min) / max_cells
    if window is None:
        cell = max(float(terrain.raster.cell), cell)
    rows = int(np.floor((n_max - n_min) / cell)) + 1
    cols = int(np.floor((e_max - e_min) / cell)) + 1
    mesh = terrain.mesh()
    tri = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces, dtype=np.int64)]  # x=east, y=north
    if window is not None:  # only the triangles that can touch the window
        keep = ((tri[:, :, 1].max(axis=1) >= n_min) & (tri[:, :, 1].min(axis=1) <= n_max)
                & (tri[:, :, 0].max(axis=1) >= e_min) & (tri[:, :, 0].min(axis=1) <= e_max))
        tri = tri[keep]
    z = rasterise_tin(np.ascontiguousarray(tri[:, :, 1]), np.ascontiguousarray(tri[:, :, 0]),
                      np.ascontiguousarray(tri[:, :, 2]), n_min, e_min, cell, rows, cols, np.nan)
    return DisplayGrid(n_min, e_min, cell, z)


def shaded_relief(grid: DisplayGrid, style: MapStyle) -> np.ndarray:
    """RGB image [rows, cols, 3] in image order (row 0 = north): land hillshaded, sea flat water."""
    z_img = np.flipud(grid.z)  # LightSource's azimuth assumes row 0 is the top of the picture
    missing = ~np.isfinite(z_img)
    z_filled = np.where(missing, 0.0, z_img)
    cmap, norm = land_colormap()
    rgb = cmap(norm(z_filled), bytes=False)[..., :3].astype(np.float32)
    ls = LightSource(azdeg=style.sun_azimuth_deg, altdeg=style.sun_altitude_deg)
    light = ls.hillshade(z_filled, vert_exag=style.vertical_exaggeration, dx=grid.cell, dy=grid.cell)
    light = light.astype(np.float32)[..., None]
    # "soft light" blend (the formula of matplotlib's blend_soft_light), in float32: a third of the time.
    rgb = 2.0 * light * rgb + (1.0 - 2.0 * light) * rgb * rgb
    rgb[z_filled <= 0.0] = to_rgb(style.sea_colour)
    rgb[missing] = to_rgb(style.no_data_colour)
    return np.clip(rgb, 0.0, 1.0)


# ---------------------------------------------------------------------------------------------------
# layers


def _draw_terrain(ax: Axes, world, grid: DisplayGrid, style: MapStyle, handles: list) -> None:
    ax.imshow(shaded_relief(grid, style), extent=grid.image_extent, origin="upper", interpolation="bilinear",
              gid="terrain", zorder=0)
    ee, nn = np.meshgrid(grid.east, grid.north)
    z = np.ma.masked_invalid(grid.z)
    coast = ax.contour(ee, nn, z, levels=[0.0], colors=[style.coastline_colour], linewidths=0.9, zorder=2)
    coast.set_gid("coastline")
    levels = world.scenario.weather.levels_m
    bounds = sorted({float(min(levels)), float(max(levels))})
    ceiling = ax.contour(ee, nn, z, levels=bounds, colors=list(style.ceiling_colours[:len(bounds)]),
                         linewidths=1.1, linestyles="solid", zorder=2)
    ceiling.set_gid("ceiling-contours")
    ax.clabel(ceiling, fmt=lambda h: f"{h:.0f} m", fontsize=7, inline=True, inline_spacing=2)
    handles += [Patch(facecolor=style.sea_colour, edgecolor="none", label="sea"),
                Line2D([], [], color=style.coastline_colour, lw=0.9, label="coastline (0 m contour)")]
    for level, colour in zip(bounds, style.ceiling_colours):
        handles.append(Line2D([], [], color=colour, lw=1.1, label=f"{level:.0f} m contour (cloud-ceiling bound)"))
    if np.isnan(grid.z).any():
        handles.append(Patch(facecolor=style.no_data_colour, edgecolor="none", label="no terrain data"))


def polygons_path(geoms) -> MplPath | None:
    """One compound path for many (Multi)Polygons given in (east, north), holes kept as holes.

    Rings are oriented (exteriors counter-clockwise, holes clockwise) so the nonzero fill rule of a
    single patch leaves the holes empty; one patch for thousands of zones draws in milliseconds."""
    parts = shapely.get_parts(shapely.orient_polygons(np.asarray(geoms, dtype=object)))
    rings = shapely.get_rings(parts)
    if len(rings) == 0:
        return None
    xy, ring_of = shapely.get_coordinates(rings, return_index=True)
    codes = np.full(len(xy), MplPath.LINETO, dtype=np.uint8)
    first = np.r_[True, ring_of[1:] != ring_of[:-1]]
    last = np.r_[ring_of[1:] != ring_of[:-1], True]
    codes[first] = MplPath.MOVETO
    codes[last] = MplPath.CLOSEPOLY
    return MplPath(xy, codes)


def _add_path_patch(ax: Axes, patch: PathPatch) -> None:
    """add_patch without autoscaling: the limits are set explicitly, and add_patch's walk over the
    curve segments of a path of all landing zones costs seconds."""
    ax.add_artist(patch)


def _draw_landing_zones(ax: Axes, world, style: MapStyle, handles: list) -> dict[str, int]:
    """All zone outlines, and each victim's target zone (closest geometric centre) highlighted."""
    zones = world.landing_zones
    path = polygons_path([z.outline for z in zones])
    if path is not None:
        _add_path_patch(ax, PathPatch(path, facecolor=style.landing_zone_colour,
                                      edgecolor=style.landing_zone_colour, alpha=0.3, lw=0.4, zorder=3,
                                      gid="landing-zones"))
    handles.append(Patch(facecolor=style.landing_zone_colour, alpha=0.45, edgecolor=style.landing_zone_colour,
                         label=f"landing zones ({len(zones)}; slope ≤ {zones.config.max_slope_deg:g}°)"))
    targets: dict[str, int] = {}
    if len(zones) == 0:
        return targets
    for v in world.victims:
        z = zones.zone_for(v.north, v.east)
        targets[v.name] = z.id
        path = polygons_path([z.outline])
        if path is not None:
            _add_path_patch(ax, PathPatch(path, facecolor="none", edgecolor=style.target_zone_colour, lw=1.8,
                                          zorder=6, gid=f"target-zone:{v.name}"))
        # The zone can be a large irregular patch: mark where the landing POMDP aims (the touchdown point).
        ax.plot([v.east, z.touchdown_east_m], [v.north, z.touchdown_north_m], color=style.target_zone_colour,
                lw=0.9, ls=":", zorder=6)
        # A ring of fixed screen size: a target zone is often a few pixels across on the whole map.
        ax.plot(z.touchdown_east_m, z.touchdown_north_m, marker="o", ms=17, mfc="none", mew=1.6,
                mec=style.target_zone_colour, zorder=11, gid=f"touchdown:{v.name}")
    if targets:
        handles.append(Line2D([], [], color=style.target_zone_colour, lw=1.8, marker="o", ms=10, mfc="none",
                              label="victim's target landing zone (ring: touchdown)"))
    return targets


def _obstacle_kinds(world) -> tuple[dict[str, str], list[str]]:
    """name -> scenario kind, and the power lines' names (their parts are named '<line> pylon k')."""
    kinds = {spec.name: spec.kind for spec in world.scenario.obstacles}
    lines = [spec.name for spec in world.scenario.obstacles if spec.kind == "power_line"]
    return kinds, lines


def _kind_of(name: str, kinds: dict[str, str], lines: list[str]) -> str:
    if name in kinds:
        return kinds[name]
    return "power_line" if any(name.startswith(line + " ") for line in lines) else "other"


OBSTACLE_MARKERS = {  # kind -> (marker, face colour, size, legend label)
    "power_line": ("s", "#222222", 4.5, "power-line pylon"),
    "mast": ("^", "#c51b7d", 8.0, "mast"),
    "tree": ("o", "#1a6b1a", 6.0, "trees"),
    "building": ("s", "#555555", 6.5, "building"),
    "other": ("o", "#333333", 5.0, "obstacle"),
}


def _draw_obstacles(ax: Axes, world, handles: list) -> dict[str, int]:
    kinds, lines = _obstacle_kinds(world)
    counts: dict[str, int] = {}
    spans = []
    points: dict[str, list[tuple[float, float]]] = {}
    for ob in world.obstacles.obstacles:
        if isinstance(ob, Capsule):
            spans.append([(ob.p0[1], ob.p0[0]), (ob.p1[1], ob.p1[0])])
            counts["span"] = counts.get("span", 0) + 1
            continue
        kind = "building" if isinstance(ob, Box) else _kind_of(ob.name, kinds, lines)
        if isinstance(ob, Box):
            c, s = np.cos(ob.yaw_rad), np.sin(ob.yaw_rad)
            u = np.array([c, s]) * ob.length / 2  # (north, east) of the long side
            w = np.array([-s, c]) * ob.width / 2
            corners = np.array([u + w, u - w, -u - w, -u + w]) + [ob.north, ob.east]
            ax.add_patch(PolygonPatch(corners[:, ::-1], closed=True, facecolor="#333333", edgecolor="none",
                                      zorder=8, gid=f"obstacle:{ob.name}"))
        elif not isinstance(ob, Cylinder):
            raise TypeError(f"cannot draw obstacle {ob!r}")
        points.setdefault(kind, []).append((ob.east, ob.north))
        counts[kind] = counts.get(kind, 0) + 1
    if spans:
        ax.add_collection(LineCollection(spans, colors="#222222", linewidths=1.3, zorder=8, gid="power-line-spans"))
    for kind, pts in points.items():
        marker, colour, size, label = OBSTACLE_MARKERS[kind]
        xy = np.array(pts)
        ax.plot(xy[:, 0], xy[:, 1], ls="none", marker=marker, ms=size, mfc=colour, mec="white", mew=0.6,
                zorder=9, gid=f"obstacles:{kind}")
        if kind == "power_line":
            handles.append(Line2D([], [], color="#222222", lw=1.3, marker=marker, ms=size, mfc=colour, mec="white",
                                  label="power line (pylons, spans)"))
        else:
            handles.append(Line2D([], [], ls="none", marker=marker, ms=size, mfc=colour, mec="white",
                                  label=label + ("s" if kind in ("mast", "building") and len(pts) > 1 else "")))
    return counts


def _zone_patch(zone, **kw):
    """A no-fly zone as a patch in (east, north)."""
    if zone.is_circle:
        return Circle((zone.centre[1], zone.centre[0]), zone.radius, **kw)
    xy = np.asarray(zone.outline, dtype=float)[:, ::-1]
    return PolygonPatch(xy, closed=True, **kw)


def _draw_no_fly_zones(ax: Axes, world, style: MapStyle, handles: list, notes: list[str]) -> None:
    starts = {spec.name: spec.active_from_step for spec in world.scenario.no_fly_zones}
    activated_by_event = {ev.zone: ev.step for ev in world.scenario.events if ev.placement == "declared"}
    active = {z.name for z in world.zones.active_zones()}
    drawn_active = drawn_pending = False
    shown = dict(world.declared_zones)
    shown.update({z.name: z for z in world.zones.zones})  # zones added live (e.g. a fence) as well
    for name, zone in shown.items():
        limits = _limits_text(zone.floor_m, zone.ceiling_m)
        if name in active:
            ax.add_patch(_zone_patch(zone, facecolor=style.no_fly_colour, alpha=0.25, edgecolor="none", zorder=4))
            ax.add_patch(_zone_patch(zone, facecolor="none", edgecolor=style.no_fly_colour, lw=1.6, zorder=5,
                                     gid=f"no-fly:{name}"))
            label, drawn_active = f"{name}{limits}", True
        else:
            step = activated_by_event.get(name, starts.get(name))
            ax.add_patch(_zone_patch(zone, facecolor="none", edgecolor=style.no_fly_colour, lw=1.4, ls="--",
                                     hatch="///", zorder=5, gid=f"no-fly-declared:{name}"))
            when = f" (from t = {step})" if step else " (inactive)"
            label, drawn_pending = f"{name}{when}{limits}", True
        c = zone.shape().centroid  # (north, east)
        ax.annotate(label, (c.y, c.x), fontsize=7, color=style.no_fly_colour, ha="center", va="center", zorder=11,
                    bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.75))
    if drawn_active:
        handles.append(Patch(facecolor=style.no_fly_colour, alpha=0.35, edgecolor=style.no_fly_colour,
                             label="no-fly zone (active)"))
    if drawn_pending:
        handles.append(Patch(facecolor="none", edgecolor=style.no_fly_colour, hatch="///", ls="--",
                             label="no-fly zone (declared, later)"))
    for ev in world.scenario.events:
        if ev.placement == "block_current_leg":
            notes.append(f"t = {ev.step}: mission control places a no-fly zone (circle, radius "
                         f"{ev.radius_m:.0f} m{_limits_text(ev.floor_m, ev.ceiling_m)}) across the current "
                         "mission leg; where depends on the flight, so it is not drawn.")
        elif ev.zone not in shown:
            notes.append(f"t = {ev.step}: no-fly zone '{ev.zone}' is activated.")


def _limits_text(floor_m: float, ceiling_m: float) -> str:
    """Altitude band of a zone, omitted when it spans everything the aircraft can fly."""
    if floor_m <= 0.0 and ceiling_m >= 5000.0:
        return ""
    return f", {max(floor_m, 0.0):.0f}–{ceiling_m:.0f} m"


def _label(ax: Axes, text: str, xy: tuple[float, float], offset: tuple[float, float], colour: str, gid: str,
           weight: str = "bold") -> None:
    ax.annotate(text, xy, xytext=offset, textcoords="offset points", fontsize=8, fontweight=weight, color=colour,
                zorder=12, gid=gid, ha="left" if offset[0] >= 0 else "right", va="center",
                bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.8))


def _draw_sites(ax: Axes, world, handles: list) -> None:
    s = world.scenario
    n0, e0 = world.start_state[0], world.start_state[1]
    ax.plot(e0, n0, marker="^", ms=11, mfc="#1a9641", mec="black", mew=0.8, ls="none", zorder=10, gid="start")
    _label(ax, f"Start ({s.start.alt_m:.0f} m)", (e0, n0), (-9, -11), "#0b5d1e", gid="label:start")
    h = world.hospital
    ax.add_patch(Circle((h.east, h.north), s.hospital.goal_radius_m, facecolor="#2b83ba", alpha=0.12,
                        edgecolor="#2b83ba", lw=1.6, zorder=5, gid="goal-area"))
    ax.add_patch(Circle((h.east, h.north), s.hospital.goal_radius_m, facecolor="none", edgecolor="#2b83ba",
                        lw=1.6, zorder=5))
    ax.plot(h.east, h.north, marker="P", ms=12, mfc="#2b83ba", mec="white", mew=1.0, ls="none", zorder=10,
            gid="hospital")
    _label(ax, h.name, (h.east, h.north), (-14, 24), "#1b4f72", gid="label:hospital")
    for v in world.victims:
        ax.plot(v.east, v.north, marker="X", ms=11, mfc="#d7191c", mec="black", mew=0.8, ls="none", zorder=10,
                gid="victim")
        when = f" — announced at t = {v.announced_step}" if v.announced_step > 0 else ""
        _label(ax, f"{v.name}{when}", (v.east, v.north), (10, 8), "#a50f15", gid=f"label:{v.name}")
    handles += [
        Line2D([], [], ls="none", marker="^", ms=10, mfc="#1a9641", mec="black", label="start"),
        Line2D([], [], ls="none", marker="P", ms=11, mfc="#2b83ba", mec="white", label="hospital"),
        Patch(facecolor="#2b83ba", alpha=0.2, edgecolor="#2b83ba", lw=1.6,
              label=f"goal area ({s.hospital.goal_radius_m:,.0f} m radius)"),
        Line2D([], [], ls="none", marker="X", ms=10, mfc="#d7191c", mec="black", label="victim"),
    ]


def _draw_victim_inset(ax: Axes, world, victim, zone, style: MapStyle) -> None:
    """A close-up of the victim's target landing zone: the zones are tens of metres across, invisible
    on the whole map."""
    # Square window holding the victim and its target zone (or, for a huge zone, the touchdown point):
    # the target can be over a kilometre from the victim.
    e_lo, n_lo, e_hi, n_hi = zone.outline.bounds
    if max(e_hi - e_lo, n_hi - n_lo) > 3.0 * style.inset_half_width_m:
        e_lo, e_hi = zone.touchdown_east_m - 100.0, zone.touchdown_east_m + 100.0
        n_lo, n_hi = zone.touchdown_north_m - 100.0, zone.touchdown_north_m + 100.0
    n_lo, n_hi = min(n_lo, victim.north), max(n_hi, victim.north)
    e_lo, e_hi = min(e_lo, victim.east), max(e_hi, victim.east)
    cn, ce = 0.5 * (n_lo + n_hi), 0.5 * (e_lo + e_hi)
    half = max(style.inset_half_width_m, 0.5 * max(n_hi - n_lo, e_hi - e_lo) + 0.15 * style.inset_half_width_m)
    window = (cn - half, cn + half, ce - half, ce + half)
    grid = display_grid(world.terrain, style.inset_cells, window)
    ax.imshow(shaded_relief(grid, style), extent=grid.image_extent, origin="upper", interpolation="bilinear",
              zorder=0)
    zones = world.landing_zones
    outlines = np.array([z.outline for z in zones], dtype=object)
    near = outlines[shapely.intersects(outlines, shapely.box(window[2], window[0], window[3], window[1]))]
    path = polygons_path(near)
    if path is not None:
        _add_path_patch(ax, PathPatch(path, facecolor=style.landing_zone_colour,
                                      edgecolor=style.landing_zone_colour, alpha=0.35, lw=0.6, zorder=3))
    target = polygons_path([zone.outline])
    if target is not None:
        _add_path_patch(ax, PathPatch(target, facecolor="none", edgecolor=style.target_zone_colour, lw=2.0,
                                      zorder=11, gid=f"inset-target-zone:{victim.name}"))
    # The target outline and touchdown ring go over the victim's marker: they are often right under it.
    ax.plot(zone.touchdown_east_m, zone.touchdown_north_m, marker="o", ms=12, mfc="none", mew=1.6,
            mec=style.target_zone_colour, zorder=11)
    ax.plot(victim.east, victim.north, marker="X", ms=9, mfc="#d7191c", mec="black", mew=0.6, ls="none",
            alpha=0.85, zorder=10, gid="inset-victim")
    for ob in world.obstacles.obstacles:  # obstacles in view, as footprints
        if isinstance(ob, Cylinder) and abs(ob.north - cn) < half and abs(ob.east - ce) < half:
            ax.add_patch(Circle((ob.east, ob.north), max(ob.radius, 6.0), facecolor="#1a6b1a", edgecolor="white",
                                lw=0.5, zorder=8))
    ax.set_xlim(window[2], window[3])
    ax.set_ylim(window[0], window[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xticks([])
    ax.set_yticks([])
    for spine in ax.spines.values():
        spine.set_edgecolor(style.target_zone_colour)
    d = math.hypot(victim.north - zone.touchdown_north_m, victim.east - zone.touchdown_east_m)
    ax.set_title(f"{victim.name}: target zone {zone.area_m2:,.0f} m², touchdown {d:,.0f} m away",
                 fontsize=7.5, pad=3)
    bar_m = style.inset_scale_bar_m * max(1, round(half / style.inset_half_width_m))
    bar = AnchoredSizeBar(ax.transData, bar_m, f"{bar_m:g} m", loc="lower left",
                          pad=0.3, borderpad=0.4, sep=2, frameon=True, size_vertical=half / 60.0,
                          fontproperties={"size": 7})
    bar.patch.set_alpha(0.8)
    ax.add_artist(bar)


def _place_insets(fig: Figure, map_ax: Axes, legend, notes_text, world, targets: dict, style: MapStyle) -> list[Axes]:
    """Stack victim close-ups in the column right of the map, between the legend and the notes."""
    victims = [v for v in world.victims if v.name in targets][:style.max_insets]
    if not victims:
        return []
    renderer = fig.canvas.get_renderer()
    to_fig = fig.transFigure.inverted()
    top = to_fig.transform(legend.get_window_extent(renderer))[0, 1]  # legend's bottom edge
    bottom = to_fig.transform(notes_text.get_window_extent(renderer))[1, 1] if notes_text is not None else \
        to_fig.transform(map_ax.get_window_extent(renderer))[0, 1]
    left = to_fig.transform(map_ax.get_window_extent(renderer))[1, 0] + 0.02
    width = 0.985 - left
    w_in, h_in = fig.get_size_inches()
    gap, title = 0.012, 0.025  # figure fractions: between insets, and room for each inset's title
    slot = (top - bottom - gap) / len(victims)
    side_h = slot - gap - title
    side = min(width, side_h * h_in / w_in)  # square insets, in figure fractions of width
    if side * w_in < 1.2:  # under 1.2 in an inset is unreadable: leave it out
        return []
    axes = []
    for k, v in enumerate(victims):
        y = top - gap - title - (k + 1) * (side * w_in / h_in) - k * (gap + title)
        iax = fig.add_axes((left + 0.5 * (width - side), y, side, side * w_in / h_in))
        iax.set_gid(f"inset:{v.name}")
        _draw_victim_inset(iax, world, v, world.landing_zones[targets[v.name]], style)
        axes.append(iax)
    return axes


def _draw_mission_path(ax: Axes, path: np.ndarray, handles: list) -> None:
    p = np.asarray(path, dtype=float)
    if p.ndim != 2 or p.shape[1] < 2 or len(p) < 2:
        raise ValueError("mission_path must be [K>=2, >=2] (north, east[, alt]) metres")
    ax.plot(p[:, 1], p[:, 0], color="black", lw=2.2, zorder=13, gid="mission-path")
    ax.plot(p[:, 1], p[:, 0], color="#ffd92f", lw=1.2, zorder=13)
    handles.append(Line2D([], [], color="#ffd92f", lw=2.0, label="mission path (current policy)"))


# ---------------------------------------------------------------------------------------------------
# map furniture


def _draw_graticule(ax: Axes, world, style: MapStyle) -> None:
    """Parallels and meridians every `graticule_step_deg`, labelled inside the top and right edges."""
    b = world.scenario.map.bounds()
    step = style.graticule_step_deg
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    lat_s, lat_n = world.frame.to_geodetic(np.array([y0, y1]), np.array([0.5 * (x0 + x1)] * 2))[0]
    lon_w, lon_e = world.frame.to_geodetic(np.array([0.5 * (y0 + y1)] * 2), np.array([x0, x1]))[1]
    lats = np.arange(np.ceil(min(lat_s, b.south) / step), np.floor(max(lat_n, b.north) / step) + 1) * step
    lons = np.arange(np.ceil(min(lon_w, b.west) / step), np.floor(max(lon_e, b.east) / step) + 1) * step
    t = np.linspace(0.0, 1.0, 60)
    lat_lo, lat_hi = min(lat_s, b.south) - step, max(lat_n, b.north) + step
    lon_lo, lon_hi = min(lon_w, b.west) - step, max(lon_e, b.east) + step
    segs, text_kw = [], dict(fontsize=7, color="#333333", zorder=12,
                             bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.7))
    for lat in lats:
        n, e = world.frame.to_local(np.full_like(t, lat), lon_lo + t * (lon_hi - lon_lo))
        segs.append(np.column_stack([e, n]))
        n_edge = float(np.interp(x1, e, n))
        if y0 < n_edge < y1:
            ax.text(x1, n_edge, f"{lat:.2f}°N ", ha="right", va="center", **text_kw)
    for lon in lons:
        n, e = world.frame.to_local(lat_lo + t * (lat_hi - lat_lo), np.full_like(t, lon))
        segs.append(np.column_stack([e, n]))
        e_edge = float(np.interp(y1, n, e))
        if x0 < e_edge < x1:
            ax.text(e_edge, y1, f"{lon:.2f}°E", ha="center", va="top", **text_kw)
    ax.add_collection(LineCollection(segs, colors="white", linewidths=0.6, linestyles=(0, (4, 3)), alpha=0.8,
                                     zorder=1.5, gid="graticule"))


def _draw_scale_and_north(ax: Axes, style: MapStyle) -> None:
    km = style.scale_bar_m / 1000.0
    bar = AnchoredSizeBar(ax.transData, style.scale_bar_m, f"{km:g} km", loc="lower right", pad=0.5,
                          borderpad=0.8, sep=4, frameon=True, size_vertical=style.scale_bar_m / 40.0,
                          fontproperties={"size": 8})
    bar.patch.set_alpha(0.8)
    bar.set_gid("scale-bar")
    ax.add_artist(bar)
    # The local frame is an azimuthal projection centred on the map: grid north is true north to within
    # a few hundredths of a degree across the map, so a plain up-arrow is honest.
    ax.add_patch(FancyArrow(0.06, 0.85, 0.0, 0.07, width=0.012, head_width=0.035, head_length=0.03,
                            length_includes_head=True, transform=ax.transAxes, facecolor="black",
                            edgecolor="white", zorder=14, gid="north-arrow"))
    ax.text(0.06, 0.935, "N", transform=ax.transAxes, ha="center", va="bottom", fontsize=12, fontweight="bold",
            zorder=14, bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.7))


def _km_axes(ax: Axes, world) -> None:
    km = FuncFormatter(lambda v, _pos: f"{v / 1000.0:g}")
    ax.xaxis.set_major_formatter(km)
    ax.yaxis.set_major_formatter(km)
    ax.xaxis.set_major_locator(MultipleLocator(5000.0))
    ax.yaxis.set_major_locator(MultipleLocator(5000.0))
    lat0, lon0 = world.frame.lat0, world.frame.lon0
    ax.set_xlabel(f"east (km) of the map centre {lat0:.4f}° N {lon0:.4f}° E", fontsize=9)
    ax.set_ylabel("north (km)", fontsize=9)
    ax.tick_params(labelsize=8)


def _weather_notes(world) -> list[str]:
    w = world.scenario.weather
    notes = [f"Cloud ceiling at the start: {w.ceiling_m:.0f} m (levels "
             f"{', '.join(f'{x:.0f}' for x in w.levels_m)} m)."]
    notes += [f"t = {r.step}: ceiling reported at {r.ceiling_m:.0f} m." for r in w.reports]
    return notes


# ---------------------------------------------------------------------------------------------------
# public API


Overlay = Callable[[Axes], None]


def draw_map(world, ax: Axes | None = None, *, style: MapStyle = MapStyle(), mission_path: np.ndarray | None = None,
             overlays: Sequence[Overlay] = (), title: str | None = None) -> Figure:
    """Draw the scenario's map onto `ax` (or a new Figure) and return the Figure.

    mission_path: [K, >=2] (north, east[, alt]) metres of the current mission policy's route, drawn on
    top when given (the CLI passes one only when a policy is actually available).
    overlays: callables `f(ax)` drawn after the base layers and before the legend (e.g. the roadmap);
    their labelled artists join the legend. They draw in the local metre frame (module docstring).
    """
    own_figure = ax is None
    if own_figure:
        fig = Figure(figsize=style.figsize_in)
        FigureCanvasAgg(fig)
        ax = fig.add_axes((0.055, 0.05, 0.64, 0.87))
    else:
        fig = ax.figure
    handles: list = []
    notes: list[str] = []
    grid = display_grid(world.terrain, style.max_display_cells)
    _draw_terrain(ax, world, grid, style, handles)
    targets = _draw_landing_zones(ax, world, style, handles)
    _draw_no_fly_zones(ax, world, style, handles, notes)
    _draw_obstacles(ax, world, handles)
    _draw_sites(ax, world, handles)
    if mission_path is not None:
        _draw_mission_path(ax, mission_path, handles)
    n_min, n_max, e_min, e_max = world.terrain.extent
    ax.set_xlim(e_min, e_max)
    ax.set_ylim(n_min, n_max)
    ax.set_aspect("equal", adjustable="box")
    _km_axes(ax, world)
    _draw_graticule(ax, world, style)
    _draw_scale_and_north(ax, style)

    before = set(ax.get_legend_handles_labels()[1])
    for overlay in overlays:
        overlay(ax)
    extra_h, extra_l = ax.get_legend_handles_labels()
    extra = [h for h, lab in zip(extra_h, extra_l) if lab not in before and not lab.startswith("_")]
    legend = ax.legend(handles=handles + extra, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8,
                       frameon=True, borderaxespad=0.0, title="Legend", title_fontsize=9)
    legend.set_gid("legend")
    notes = _weather_notes(world) + notes
    notes_text = None
    if notes:
        body = "\n".join(textwrap.fill(n, 46, subsequent_indent="  ") for n in notes)
        notes_text = ax.text(1.02, 0.0, "Notes\n" + body, transform=ax.transAxes, ha="left", va="bottom",
                             fontsize=8, gid="notes", bbox=dict(boxstyle="round,pad=0.4", fc="white", ec="#999999"))
    if own_figure and style.max_insets > 0:
        _place_insets(fig, ax, legend, notes_text, world, targets, style)
    s = world.scenario
    fig.suptitle(title or f"{s.name}: {s.description}", fontsize=13, fontweight="bold", x=0.055, ha="left",
                 y=0.985)
    ax.set_title(f"terrain: {world.terrain.source}", fontsize=9, loc="left", color="#333333")
    return fig


def write_map(world, out_path: str | os.PathLike, dpi: float = 120.0, **draw_kwargs) -> Path:
    """Draw and save the map as PNG atomically: a temporary file beside the target, then os.replace, so a
    reader never sees a half-written picture and a failure leaves the old file untouched."""
    out = Path(out_path)
    fig = draw_map(world, **draw_kwargs)
    with atomic_write(out, "wb", permissions=ordinary_file_mode()) as fh:   # an ordinary file, not 0600
        fig.savefig(fh, format="png", dpi=dpi)
    return out
