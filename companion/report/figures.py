"""The flight pictures of `sm2p report`: the flight over the scenario map, and its timeline.

Both are matplotlib Figures (Agg, no display) built from a FlightLog. Every drawn series carries a gid
("track:truth", "belief:mean", "alt:terrain", ...) so that tests and tools can find what was drawn.
Map axes are the map picture's: local metres, x = east, y = north.
"""
from __future__ import annotations

import math

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PatchCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Polygon

from companion.report.flightlog import ACTION_NAMES, FlightLog, action_name, outcome_line

ACTION_COLOURS = ("#2ca02c", "#d62728", "#1f77b4", "#8c564b", "#9467bd", "#e377c2", "#7f7f7f", "#ff7f0e")
NO_ADVICE_COLOUR = "#000000"
EVENT_COLOURS = {"zones": "#d62728", "victims": "#9467bd", "ceiling": "#17becf", "pickup": "#ff7f0e",
                 "landing": "#8c564b"}


def _local(world, lat, lon) -> tuple[np.ndarray, np.ndarray]:
    n, e = world.frame.to_local(np.asarray(lat, dtype=float), np.asarray(lon, dtype=float))
    return np.atleast_1d(np.asarray(n, dtype=float)), np.atleast_1d(np.asarray(e, dtype=float))


def _position_at(world, log: FlightLog, step: int) -> tuple[float, float] | None:
    """(east, north) of the aircraft at a step: truth, else reported, else the belief mean."""
    for table in (log.truth, log.reported):
        if table:
            k = min(table, key=lambda s: abs(s - step))
            n, e = _local(world, table[k].lat, table[k].lon)
            return float(e[0]), float(n[0])
    return None


def flight_overlay(world, log: FlightLog, outcome: dict | None):
    """An overlay for scenarios.map_picture.draw_map: the flight drawn over the scenario map."""

    def draw(ax) -> None:
        kind, fixes = log.track()
        xs, ys = [], []
        if fixes:
            n, e = _local(world, [f.lat for f in fixes], [f.lon for f in fixes])
            xs, ys = list(e), list(n)
            ax.plot(e, n, "-", color="#111111", lw=2.0, zorder=20, gid=f"track:{kind}",
                    label="flown track (truth)" if kind == "truth" else "flown track (reported positions)")
        if kind == "truth" and log.reported:
            rep = [log.reported[k] for k in sorted(log.reported)]
            n, e = _local(world, [f.lat for f in rep], [f.lon for f in rep])
            ax.plot(e, n, ".", color="#555555", ms=2.5, zorder=19, gid="track:reported", label="reported positions")
        adv = [log.advice[k] for k in sorted(log.advice) if log.advice[k].mean is not None]
        if adv:
            n, e = _local(world, [a.mean[0] for a in adv], [a.mean[1] for a in adv])
            ax.plot(e, n, "--", color="#1f77b4", lw=1.2, zorder=21, gid="belief:mean", label="belief mean")
            patches = [Circle((ee, nn), 2.0 * a.position_std) for ee, nn, a in zip(e, n, adv)
                       if math.isfinite(a.position_std)]
            if patches:
                coll = PatchCollection(patches, facecolor="#1f77b4", edgecolor="none", alpha=0.18, zorder=18)
                coll.set_gid("belief:spread")
                ax.add_collection(coll)
                ax.plot([], [], "o", color="#1f77b4", alpha=0.3, ms=8, label="belief spread (2 sigma)")
            colours = [ACTION_COLOURS[a.action] if 0 <= a.action < 8 else NO_ADVICE_COLOUR for a in adv]
            sc = ax.scatter(e, n, s=14, c=colours, zorder=22, edgecolors="white", linewidths=0.3)
            sc.set_gid("advice:actions")
            for a in sorted({a.action for a in adv}):
                ax.plot([], [], "o", color=ACTION_COLOURS[a] if 0 <= a < 8 else NO_ADVICE_COLOUR, ms=5,
                        label=f"advised {action_name(a)}")
            _draw_targets(ax, world, log, adv)
        _draw_mission_points(ax, world, log)
        _draw_events(ax, world, log)
        _draw_end(ax, world, log, outcome, xs, ys)

    return draw


def _draw_targets(ax, world, log: FlightLog, adv) -> None:
    """The mission target line: from the belief mean to the mission target, each time the target changes,
    and the sequence of targets."""
    last = None
    tx, ty = [], []
    for a in adv:
        if a.target is None:
            continue
        tn, te = _local(world, a.target[0], a.target[1])
        mn, me = _local(world, a.mean[0], a.mean[1])
        key = (round(a.target[0], 5), round(a.target[1], 5))
        if key != last:
            ax.plot([me[0], te[0]], [mn[0], tn[0]], ":", color="#9467bd", lw=1.0, zorder=17, gid=f"target:k{a.step}")
            tx.append(float(te[0]))
            ty.append(float(tn[0]))
            last = key
    if tx:
        ax.plot(tx, ty, "D", color="#9467bd", ms=5, zorder=23, gid="mission:targets", label="mission targets")
        ax.plot([], [], ":", color="#9467bd", label="mission target line")


def _draw_mission_points(ax, world, log: FlightLog) -> None:
    for label, lat, lon, _alt, step in log.victims:
        n, e = _local(world, lat, lon)
        ax.plot(e, n, "P", color="#9467bd", ms=9, mec="white", zorder=24, gid=f"victim:{label}")
        ax.annotate(f"{label} (k{step})", (e[0], n[0]), xytext=(6, -14), textcoords="offset points", fontsize=7,
                    color="#4b2a7a", zorder=25)
    lands = [k for k, (applied, _adv, _f) in log.pilot.items() if applied == 7]
    if not log.pilot:
        lands = [k for k, a in log.advice.items() if a.action == 7]
    picks = [k for k, (_a, _b, f) in log.pilot.items() if f & 16]
    for steps, marker, colour, gid, label in ((lands, "v", "#8c564b", "landings", "landing"),
                                             (picks, "*", "#ff7f0e", "pickups", "pick-up")):
        pts = [p for p in (_position_at(world, log, k) for k in sorted(steps)) if p is not None]
        if pts:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker, color=colour, ms=11, mec="black", mew=0.6,
                    zorder=26, gid=gid, label=label, ls="none")
    for step, s in log.zones:
        if s.kind == "circle":
            n, e = _local(world, s.points[0][0], s.points[0][1])
            patch = Circle((e[0], n[0]), s.radius_m, fc="#d62728", ec="#d62728", alpha=0.25, lw=1.5, zorder=16)
        else:
            n, e = _local(world, [p[0] for p in s.points], [p[1] for p in s.points])
            patch = Polygon(np.column_stack([e, n]), closed=True, fc="#d62728", ec="#d62728", alpha=0.25, zorder=16)
        patch.set_gid(f"zone:k{step}")
        ax.add_patch(patch)
        cx, cy = patch.get_center() if hasattr(patch, "get_center") else np.mean(patch.get_xy(), axis=0)
        ax.annotate(f"no-fly zone from k{step}", (cx, cy), fontsize=7, color="#8b0000", ha="center", zorder=25)


def _draw_events(ax, world, log: FlightLog) -> None:
    for ev in log.events:
        if ev.kind not in ("zones", "victims", "ceiling"):
            continue
        p = _position_at(world, log, ev.step)
        if p is None:
            continue
        ax.plot(*p, "o", mfc="none", mec=EVENT_COLOURS.get(ev.kind, "black"), ms=10, mew=1.5, zorder=27,
                gid=f"event:{ev.kind}:k{ev.step}")
        ax.annotate(f"k{ev.step}: {ev.text}", p, xytext=(8, -10), textcoords="offset points", fontsize=7,
                    color=EVENT_COLOURS.get(ev.kind, "black"), zorder=28,
                    bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.8))


def _draw_end(ax, world, log: FlightLog, outcome, xs, ys) -> None:
    o = outcome or log.outcome or {}
    if xs:
        good = o.get("outcome") == "success"
        ax.plot(xs[-1], ys[-1], "o" if good else "X", color="#2ca02c" if good else "#d62728", ms=13, mec="black",
                zorder=29, gid="track:end", label="end of flight")
    ax.text(0.01, 0.99, outcome_line(log, outcome), transform=ax.transAxes, ha="left", va="top", fontsize=10,
            fontweight="bold", zorder=30, gid="outcome",
            color="#1a6b1a" if o.get("outcome") == "success" else "#8b0000",
            bbox=dict(boxstyle="round,pad=0.4", fc="white", ec="#999999", alpha=0.9))


def map_figure(world, log: FlightLog, outcome: dict | None) -> Figure:
    from scenarios.map_picture import MapStyle, draw_map

    s = world.scenario
    # The whole map (the graticule, scale bar and north arrow are placed for it); no zone close-ups:
    # the flight's legend needs their room.
    return draw_map(world, style=MapStyle(max_insets=0), overlays=[flight_overlay(world, log, outcome)],
                    title=f"{s.name}: the flight of {log.path.name}")


# ----- the timeline ------------------------------------------------------------------------------
def _series(table: dict, value) -> tuple[np.ndarray, np.ndarray]:
    ks = sorted(table)
    return np.asarray(ks, dtype=float), np.asarray([value(table[k]) for k in ks], dtype=float)


def _legend(ax, **kw) -> None:
    """The panel's legend, or a note that the log has nothing for it."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)
    else:
        ax.text(0.5, 0.5, "not in this log", transform=ax.transAxes, ha="center", va="center", color="#999999",
                fontsize=9)


def timeline_figure(world, log: FlightLog, outcome: dict | None) -> Figure:
    fig = Figure(figsize=(13.0, 11.0))
    FigureCanvasAgg(fig)
    axes = fig.subplots(6, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1.6, 1.6, 1.6, 1.6, 0.7],
                                                         "hspace": 0.12})
    ax_alt, ax_speed, ax_fuel, ax_spread, ax_plan, ax_strip = axes
    kind, fixes = log.track()
    steps = np.asarray([f.step for f in fixes], dtype=float)
    adv = {k: a for k, a in log.advice.items() if a.mean is not None}
    _altitude_panel(ax_alt, world, log, kind, fixes, steps, adv)
    _speed_panel(ax_speed, kind, fixes, steps, adv)
    _fuel_panel(ax_fuel, world, log, adv)
    _belief_and_planning_panels(ax_spread, ax_plan, log)
    _advice_strip(ax_strip, log)
    _event_marks(axes, log)
    for ax in axes[:-1]:
        ax.grid(True, alpha=0.3)
    o = outcome or log.outcome or {}
    fig.suptitle(f"{world.scenario.name}: timeline of {log.path.name} - {outcome_line(log, outcome)}", fontsize=11,
                 fontweight="bold", color="#1a6b1a" if o.get("outcome") == "success" else "#8b0000", x=0.06,
                 ha="left", y=0.995)
    fig.subplots_adjust(left=0.06, right=0.94, top=0.96, bottom=0.07)
    return fig


def _altitude_panel(ax, world, log: FlightLog, kind: str, fixes, steps: np.ndarray, adv: dict) -> None:
    """Altitude against the terrain below and the ceiling."""
    if fixes:
        n, e = _local(world, [f.lat for f in fixes], [f.lon for f in fixes])
        ground = np.asarray(world.terrain.surface(n, e), dtype=float)
        ax.fill_between(steps, 0.0, ground, color="#c8b48a", alpha=0.7, step=None, gid="alt:terrain")
        ax.plot(steps, ground, color="#8b6d3a", lw=1.0, label="terrain below", gid="alt:terrain_line")
        ax.plot(steps, [f.alt for f in fixes], color="#111111", lw=1.8, gid=f"alt:{kind}",
                label="altitude (truth)" if kind == "truth" else "altitude (reported)")
    if kind == "truth" and log.reported:
        k, v = _series(log.reported, lambda f: f.alt)
        ax.plot(k, v, ".", color="#555555", ms=2.5, label="reported", gid="alt:reported")
    if adv:
        k, v = _series(adv, lambda a: a.mean[2])
        ax.plot(k, v, "--", color="#1f77b4", lw=1.0, label="belief mean", gid="alt:belief")
    last = max([log.last_step] + list(steps.tolist() or [0]))
    ceil_steps, ceil_vals = _ceiling_series(world, log, last)
    ax.step(ceil_steps, ceil_vals, where="post", color="#17becf", lw=1.5, ls="-.", label="cloud ceiling",
            gid="alt:ceiling")
    ax.set_ylabel("m MSL")
    _legend(ax, loc="upper right", fontsize=7, ncol=3)


def _speed_panel(ax, kind: str, fixes, steps: np.ndarray, adv: dict) -> None:
    if fixes:
        ax.plot(steps, [f.speed for f in fixes], color="#111111", lw=1.4, gid=f"speed:{kind}",
                label="speed (truth)" if kind == "truth" else "ground speed (reported)")
    if adv:
        k, v = _series(adv, lambda a: a.mean[4])
        ax.plot(k, v, "--", color="#1f77b4", lw=1.0, label="belief mean", gid="speed:belief")
    ax.set_ylabel("m/s")
    _legend(ax, loc="upper right", fontsize=7, ncol=2)


def _fuel_panel(ax, world, log: FlightLog, adv: dict) -> None:
    """Fuel on board against the mission planner's need."""
    full = float(world.scenario.fuel.full_kg)
    if log.fuel_pct:
        k, v = _series(log.fuel_pct, lambda p: p * full / 100.0)
        ax.plot(k, v, color="#111111", lw=1.4, label="fuel on board (gauge)", gid="fuel:gauge")
    if adv:
        k, v = _series(adv, lambda a: a.mean[5])
        ax.plot(k, v, "--", color="#1f77b4", lw=1.0, label="belief mean", gid="fuel:belief")
        k, v = _series(log.advice, lambda a: a.fuel_need)
        if np.isfinite(v).any():
            ax.plot(k, v, color="#d62728", lw=1.2, label="mission planner's need", gid="fuel:need")
    ax.set_ylabel("kg")
    _legend(ax, loc="upper right", fontsize=7, ncol=3)


def _belief_and_planning_panels(ax_spread, ax_plan, log: FlightLog) -> None:
    """The belief's spread and ESS; the planning time and episodes of each step."""
    if log.advice:
        k, v = _series(log.advice, lambda a: a.position_std)
        ax_spread.plot(k, v, color="#1f77b4", lw=1.2, label="position spread (m)", gid="spread:position")
        k2, v2 = _series(log.advice, lambda a: a.altitude_std)
        ax_spread.plot(k2, v2, color="#aec7e8", lw=1.0, label="altitude spread (m)", gid="spread:altitude")
        twin = ax_spread.twinx()
        k3, v3 = _series(log.advice, lambda a: a.ess / a.particles if a.particles else math.nan)
        twin.plot(k3, v3, color="#ff7f0e", lw=1.0, label="ESS / particles", gid="spread:ess")
        twin.set_ylim(0.0, 1.05)
        twin.set_ylabel("ESS / N", fontsize=8)
        twin.legend(loc="upper left", fontsize=7)
        k, v = _series(log.advice, lambda a: a.planning_ms)
        ax_plan.bar(k, v, width=0.8, color="#7f7f7f", label="planning ms", gid="plan:ms")
        twin2 = ax_plan.twinx()
        k2, v2 = _series(log.advice, lambda a: a.episodes)
        twin2.plot(k2, v2, ".-", color="#2ca02c", ms=3, lw=0.8, label="episodes", gid="plan:episodes")
        twin2.set_ylabel("episodes", fontsize=8)
        twin2.legend(loc="upper left", fontsize=7)
    ax_spread.set_ylabel("m")
    _legend(ax_spread, loc="upper right", fontsize=7)
    ax_plan.set_ylabel("ms")
    _legend(ax_plan, loc="upper right", fontsize=7)


def _advice_strip(ax, log: FlightLog) -> None:
    """The advice strip and, below it, what the pilot flew when the log says."""
    for k, a in log.advice.items():
        colour = ACTION_COLOURS[a.action] if 0 <= a.action < 8 else NO_ADVICE_COLOUR
        ax.broken_barh([(k - 0.5, 1.0)], (0.5, 0.45), facecolors=colour, gid=f"strip:k{k}")
    for k, (applied, advised, flags) in log.pilot.items():
        colour = ACTION_COLOURS[applied] if 0 <= applied < 8 else NO_ADVICE_COLOUR
        ax.broken_barh([(k - 0.5, 1.0)], (0.0, 0.45), facecolors=colour, gid=f"flown:k{k}",
                       edgecolor="black" if flags & 2 else "none")
    ax.set_yticks([0.225, 0.725], ["flown", "advised"], fontsize=8)
    ax.set_ylim(0.0, 1.0)
    handles = [Line2D([], [], color=c, lw=6, label=n) for n, c in zip(ACTION_NAMES, ACTION_COLOURS)
               if any(a.action == ACTION_NAMES.index(n) for a in log.advice.values())
               or any(p[0] == ACTION_NAMES.index(n) for p in log.pilot.values())]
    if handles:
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.45), ncol=8, fontsize=7,
                  frameon=False)
    ax.set_xlabel("step (5 s each)")


def _event_marks(axes, log: FlightLog) -> None:
    """Events: vertical marks in every panel, named in the top one."""
    for ev in log.events:
        colour = EVENT_COLOURS.get(ev.kind, "#444444")
        for ax in axes:
            ax.axvline(ev.step, color=colour, lw=1.0, ls="--", alpha=0.8, gid=f"event:{ev.kind}:k{ev.step}")
        axes[0].annotate(ev.text, (ev.step, 1.0), xycoords=("data", "axes fraction"), rotation=90, fontsize=7,
                         va="top", ha="right", color=colour)


def _ceiling_series(world, log: FlightLog, last: int) -> tuple[list, list]:
    reports = log.ceilings or [(0, float(world.scenario.weather.ceiling_m))]
    ks = [min(reports[0][0], 0)] + [k for k, _ in reports[1:]] + [last]
    vs = [reports[0][1]] + [v for _, v in reports[1:]] + [reports[-1][1]]
    return ks, vs
