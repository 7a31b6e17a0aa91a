"""`sm2p report RUN.tlog [--out DIR] [--scenario N|FILE] [--terrain FILE]`."""
from __future__ import annotations

import json


def run_report(args) -> int:
    from companion.report import make_report

    report = make_report(args.tlog, args.out, scenario=args.scenario, terrain=args.terrain)
    print(json.dumps({"command": "report", "tlog": str(args.tlog), "scenario": report.scenario,
                      "outcome": (report.outcome or report.log.outcome or {}).get("outcome"),
                      "steps": len(report.log.steps), "advice": len(report.log.advice),
                      "files": {k: str(v) for k, v in report.files.items()}, "cannot_draw": report.missing}))
    return 0


def register(subparsers, bench) -> None:
    p = subparsers.add_parser(
        "report", help="the flight pictures and the report page of a run, from its tlog",
        description="Draw a run from its tlog (the SITL's or the companion's): the flight over the scenario map, "
                    "the timeline, and RUN-report.html, one self-contained page with both, the outcome, the advice "
                    "per step and the configuration. Says what it cannot draw from a foreign tlog.")
    p.add_argument("tlog", help="the .tlog file")
    p.add_argument("--out", metavar="DIR", default=None, help="where the files go (default: beside the tlog)")
    p.add_argument("--scenario", default=None,
                   help="1, 2, 3 or a scenario .toml (default: told from the run's files or the log)")
    p.add_argument("--terrain", help="terrain file (default: $SM2P_TERRAIN, else the scenario's)")
    p.set_defaults(func=run_report)
