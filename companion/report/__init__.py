"""`sm2p report RUN.tlog [--out DIR]`: the flight pictures and the flight report page of a run.

From a tlog (the SITL's or the companion's; `sm2p fly` calls it at the end) it writes
- `RUN-flight.png`: the flight over the scenario map (track, belief, advice, mission targets,
  pick-ups and landings, events, outcome);
- `RUN-timeline.png`: altitude / terrain / ceiling, speed, fuel and need, spread and ESS, planning,
  the advice strip, events;
- `RUN-report.html`: one self-contained page with both pictures embedded, the outcome, the per-step
  advice table, the events and the run's configuration.
The run's JSON files beside the log (the SITL's outcome `RUN.json`, the companion's `RUN-companion.json`)
add the outcome's detail and the configuration when they are there; the log alone is enough to draw.
A log without what a picture needs (a foreign autopilot's, no companion, no SITL) is drawn as far as it
goes, and `missing` says in words what could not be drawn.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from companion.report.flightlog import FlightLog, read_flight_log
from scenarios.cli_types import output_dir
from scenarios.errors import UserError

SHIPPED_BY_FILE = {"scenario1.toml": "1", "scenario2.toml": "2", "scenario3.toml": "3"}
SHIPPED_BY_NAME = {"scenario-1": "1", "scenario-2": "2", "scenario-3": "3"}


@dataclass
class Report:
    log: FlightLog
    scenario: str | None
    outcome: dict | None
    companion_summary: dict | None
    missing: list[str] = field(default_factory=list)
    files: dict = field(default_factory=dict)          # "flight" | "timeline" | "html" -> Path
    figures: dict = field(default_factory=dict)        # "flight" | "timeline" -> matplotlib Figure


def _stem(tlog: Path) -> str:
    name = tlog.name[:-5] if tlog.name.endswith(".tlog") else tlog.stem
    return name[:-len("-companion")] if name.endswith("-companion") else name


def sidecars(tlog: Path) -> tuple[dict | None, dict | None]:
    """(the SITL's outcome JSON, the companion's summary JSON) beside the log, when there."""
    stem = _stem(tlog)
    outcome = summary = None
    for path in (tlog.with_name(f"{stem}.json"),):
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(data, dict) and str(data.get("schema", "")).startswith("sm2p.sitl.outcome"):
            outcome = data
    for path in (tlog.with_name(f"{stem}-companion.json"), tlog.with_name(f"{stem}.json")):
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(data, dict) and "advice_sent" in data:
            summary = data
            break
    return outcome, summary


def resolve_scenario(log: FlightLog, outcome: dict | None, given: str | None) -> str | None:
    """The scenario to draw over: the flag, else the run's outcome JSON, else the SITL's ready text, else
    the shipped scenario whose map holds the track."""
    if given:
        return given
    if outcome and outcome.get("scenario_file"):
        f = str(outcome["scenario_file"])
        if f in SHIPPED_BY_FILE:
            return SHIPPED_BY_FILE[f]
        if Path(f).is_file():
            return f
    if log.scenario_name in SHIPPED_BY_NAME:
        return SHIPPED_BY_NAME[log.scenario_name]
    _, fixes = log.track()
    if fixes:
        from scenarios.scenario import load_scenario

        f = fixes[0]
        for name in ("1", "2", "3"):
            if bool(load_scenario(name).map.bounds().contains(f.lat, f.lon)):
                return name
    return None


def make_report(tlog: str | Path, out_dir: str | Path | None = None, scenario: str | None = None,
                terrain: str | None = None, world=None, dpi: float = 100.0, pictures: bool = True) -> Report:
    from companion.report.page import write_page
    from scenarios.world import load_world

    tlog = Path(tlog)
    if not tlog.is_file():
        raise UserError(f"{tlog}: tlog not found")
    try:
        log = read_flight_log(tlog)
    except (OSError, ValueError) as exc:
        raise UserError(f"{tlog}: cannot read ({exc})") from None
    if log.packets == 0:
        raise UserError(f"{tlog}: no MAVLink packets (not a tlog?)")
    out = output_dir("--out", out_dir if out_dir is not None else tlog.parent)
    outcome, summary = sidecars(tlog)
    name = scenario or resolve_scenario(log, outcome, None)
    report = Report(log, name, outcome, summary, missing=log.missing())
    if outcome is not None:
        report.missing = [m for m in report.missing if "outcome" not in m]
    if not log.is_sm2p:
        report.missing.insert(0, "not an SM2P flight (no SM2P SITL, companion or advice in the log): only the "
                                 "positions the autopilot reported can be drawn")
    stem = _stem(tlog) if not tlog.name.endswith("-companion.tlog") else tlog.name[:-5]
    if pictures and name is None:
        report.missing.insert(0, "no scenario could be told from the log (and no --scenario): no map, no terrain "
                                 "below, no pictures")
    elif pictures:
        from companion.report.figures import map_figure, timeline_figure   # matplotlib: only for pictures

        if world is None:
            world = load_world(name, terrain=terrain)
        for key, build in (("flight", map_figure), ("timeline", timeline_figure)):
            fig = build(world, log, outcome)
            path = out / f"{stem}-{key}.png"
            _save(fig, path, dpi)
            report.figures[key] = fig
            report.files[key] = path
    report.files["html"] = write_page(report, out / f"{stem}-report.html")
    return report


def _save(fig, path: Path, dpi: float) -> None:
    from scenarios.atomic import atomic_write, ordinary_file_mode

    with atomic_write(path, "wb", permissions=ordinary_file_mode()) as fh:
        fig.savefig(fh, format="png", dpi=dpi)
