"""RUN-report.html: one self-contained page (the pictures embedded as data: URIs, no script, no
external resource) with the outcome, the flight pictures, the events, the per-step advice table and the
run's configuration."""
from __future__ import annotations

import base64
import html
import math
from pathlib import Path

from companion.report.flightlog import SEVERITY_NAMES, action_name, outcome_line
from scenarios.atomic import atomic_write

MISSION_WORDS = {0: "none", 1: "move", 2: "pick-up", 3: "give-up"}
STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #222; }
h1 { font-size: 1.4em; } h2 { font-size: 1.15em; margin-top: 1.6em; }
.outcome { font-size: 1.3em; font-weight: bold; padding: 0.5em 0.8em; border-radius: 6px; display: inline-block; }
.success { background: #e3f4e3; color: #1a6b1a; } .failure, .unknown, .interrupted { background: #fbe5e5; color: #8b0000; }
img { max-width: 100%; border: 1px solid #ccc; }
table { border-collapse: collapse; font-size: 0.85em; }
td, th { border: 1px solid #ccc; padding: 2px 6px; text-align: right; } th { background: #f0f0f0; }
td.l, th.l { text-align: left; }
.missing li { color: #8b4500; }
"""


def _num(x, fmt: str = "{:.1f}") -> str:
    try:
        return fmt.format(x) if x is not None and math.isfinite(float(x)) else "-"
    except (TypeError, ValueError):
        return html.escape(str(x))


def _img(path: Path | None, alt: str) -> str:
    if path is None or not Path(path).is_file():
        return f"<p>(no {html.escape(alt)})</p>"
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _config_rows(report) -> list[tuple[str, str]]:
    rows = [("tlog", str(report.log.path)), ("scenario", str(report.scenario or "unknown")),
            ("packets", str(report.log.packets))]
    if report.log.autopilot:
        rows.append(("autopilot", f"system {report.log.autopilot[0]}, component {report.log.autopilot[1]}"))
    s = report.companion_summary or {}
    for k, v in (s.get("config") or {}).items():
        rows.append((f"companion {k}", str(v)))
    for k in ("guide", "roadmap", "mission_solver", "region", "victim_chosen", "policy_versions"):
        if s.get(k) is not None:
            rows.append((f"companion {k}", str(s[k])))
    o = report.outcome or {}
    for k, v in (o.get("config") or {}).items():
        rows.append((f"SITL {k}", str(v)))
    for k, v in sorted(report.log.params.items()):
        rows.append((f"parameter {k}", f"{v:g}"))
    adv = list(report.log.advice.values())
    if adv and not s:
        rows.append(("particles (from the advice)", str(adv[-1].particles)))
    return rows


def render(report) -> str:
    log = report.log
    o = report.outcome or log.outcome or {}
    status = str(o.get("outcome", "unknown"))
    parts = [f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>SM2P flight report: "
             f"{html.escape(log.path.name)}</title><style>{STYLE}</style></head><body>",
             f"<h1>SM2P flight report: {html.escape(log.path.name)}</h1>",
             f'<p id="outcome" class="outcome {html.escape(status)}">{html.escape(outcome_line(log, report.outcome))}</p>']
    steps = log.steps
    parts.append(f"<p>{len(steps)} steps in the log, {len(log.advice)} advised; scenario "
                 f"{html.escape(str(report.scenario or 'unknown'))}.</p>")
    if report.missing:
        parts.append('<h2>What this log cannot show</h2><ul class="missing">' +
                     "".join(f"<li>{html.escape(m)}</li>" for m in report.missing) + "</ul>")
    parts.append("<h2>The flight</h2>" + _img(report.files.get("flight"), "flight map"))
    parts.append("<h2>Timeline</h2>" + _img(report.files.get("timeline"), "timeline"))
    parts.append('<h2>Events</h2><table id="events"><tr><th>step</th><th class="l">event</th></tr>')
    for ev in sorted(log.events, key=lambda e: e.step):
        parts.append(f"<tr><td>{ev.step}</td><td class=\"l\">{html.escape(ev.text)}</td></tr>")
    parts.append("</table>")
    parts.append('<h2>Messages</h2><table id="texts"><tr><th>step</th><th class="l">severity</th>'
                 '<th class="l">from</th><th class="l">text</th></tr>')
    for k, sev, text, src in log.texts:
        if src[1] == 191 and text.startswith("k") and sev == 6:
            continue             # the advice in words: the table below has it
        parts.append(f"<tr><td>{k}</td><td class=\"l\">{SEVERITY_NAMES[sev] if 0 <= sev < 8 else sev}</td>"
                     f"<td class=\"l\">{src[0]}/{src[1]}</td><td class=\"l\">{html.escape(text)}</td></tr>")
    parts.append("</table>")
    parts.append('<h2>Advice per step</h2><table id="advice"><tr><th>step</th><th class="l">advised</th>'
                 '<th class="l">flown</th><th class="l">mission</th><th>target id</th><th>Q</th>'
                 '<th>spread m</th><th>ESS</th><th>episodes</th><th>planning ms</th><th>fuel kg</th>'
                 '<th>need kg</th><th>flags</th></tr>')
    for k in sorted(log.advice):
        a = log.advice[k]
        flown = log.pilot.get(k)
        flown_text = "-" if flown is None else action_name(flown[0]) + (" (deviated)" if flown[2] & 2 else "")
        fuel = a.mean[5] if a.mean is not None else None
        parts.append(f"<tr><td>{k}</td><td class=\"l\">{action_name(a.action)}</td><td class=\"l\">{flown_text}</td>"
                     f"<td class=\"l\">{MISSION_WORDS.get(a.mission_action, a.mission_action)}</td>"
                     f"<td>{a.target_id if a.target_id != 0xFFFF else '-'}</td><td>{_num(a.expected_value)}</td>"
                     f"<td>{_num(a.position_std)}</td><td>{_num(a.ess, '{:.0f}')}</td><td>{a.episodes}</td>"
                     f"<td>{_num(a.planning_ms, '{:.0f}')}</td><td>{_num(fuel)}</td><td>{_num(a.fuel_need)}</td>"
                     f"<td>{a.flags}</td></tr>")
    parts.append("</table>")
    parts.append('<h2>Configuration</h2><table id="config">' +
                 "".join(f"<tr><th class=\"l\">{html.escape(k)}</th><td class=\"l\">{html.escape(v)}</td></tr>"
                         for k, v in _config_rows(report)) + "</table>")
    parts.append("</body></html>\n")
    return "\n".join(parts)


def write_page(report, path: Path) -> Path:
    text = render(report)
    with atomic_write(path, "w", permissions=0o644) as fh:
        fh.write(text)
    return path
