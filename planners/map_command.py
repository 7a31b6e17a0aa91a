"""`sm2p map`: the map picture of a scenario (scenarios/map_picture.py), with a roadmap and the mission
route of its initial policy on top when `--roadmap` asks for it.

The picture belongs to the world model; the command lives here, in the planners layer, because its
roadmap overlay does (the scenarios layer imports no planner).
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

from scenarios.cli_types import output_file
from scenarios.errors import UserError
from scenarios.scenario import SHIPPED

MAX_DPI = 600  # 12 x 11 in at 600 dpi is already a 48-megapixel picture


def register_map(subparsers) -> None:
    p = subparsers.add_parser(
        "map", help="draw the map picture of a scenario (PNG)",
        description="Draw a scenario's map: hillshaded terrain, coastline, the cloud-ceiling contours, start, "
                    "hospital and goal area, victims, obstacles, no-fly zones and landing zones. With --roadmap, "
                    "the roadmap is drawn on top.")
    p.add_argument("--scenario", required=True, metavar="N",
                   help="1, 2, 3 (the shipped scenarios) or a path to a scenario .toml file")
    p.add_argument("--terrain", metavar="FILE",
                   help="terrain file (.obj lon/lat/metre TIN or .hgt SRTM tile); default: $SM2P_TERRAIN, "
                        "then the scenario's terrain.source, then the embedded terrain")
    p.add_argument("--out", required=True, metavar="FILE.png", help="where to write the picture (PNG)")
    p.add_argument("--roadmap", metavar="FILE", help="a roadmap file to draw on top, with its mission route")
    p.add_argument("--dpi", type=float, default=120.0, metavar="D", help="resolution (default 120)")
    p.set_defaults(func=run_map)


def _check_map_flags(args: argparse.Namespace) -> Path:
    """Every flag checked before any work, each error naming its flag."""
    if args.scenario not in SHIPPED and not Path(args.scenario).is_file():
        raise UserError(f"--scenario {args.scenario}: unknown scenario (use 1, 2, 3 or a path to a .toml file)")
    if args.terrain is not None:
        _check_readable("--terrain", args.terrain)
    if args.roadmap is not None:
        _check_readable("--roadmap", args.roadmap)
    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise UserError(f"--out {args.out}: the picture is written as PNG: the file name must end in .png")
    output_file("--out", out)
    if not (0.0 < args.dpi <= MAX_DPI):
        raise UserError(f"--dpi {args.dpi:g}: must be in (0, {MAX_DPI}]")
    return out


def _check_readable(flag: str, value: str) -> None:
    p = Path(value)
    if not p.exists():
        raise UserError(f"{flag} {value}: file not found")
    if not p.is_file():
        raise UserError(f"{flag} {value}: not a file")
    if not os.access(p, os.R_OK):
        raise UserError(f"{flag} {value}: file is not readable")


def run_map(args: argparse.Namespace) -> int:
    out = _check_map_flags(args)
    from scenarios.map_picture import write_map
    from scenarios.world import load_world

    world = load_world(args.scenario, terrain=args.terrain)
    overlays = []
    if args.roadmap is not None:
        overlays.append(roadmap_overlay(args.roadmap, world))
    write_map(world, out, dpi=args.dpi, overlays=overlays)
    print(f"wrote {out}", file=sys.stderr)
    return 0


def roadmap_overlay(path: str, world):
    """The roadmap layer of the picture: the graph and the mission path of the current policy
    (`draw_roadmap(..., path=...)`, the path from `mission_path(world, roadmap)`). Imported when the
    flag asks for it, so that a map without a roadmap loads no planner."""
    try:
        plot = importlib.import_module("planners.roadmap.plot")
    except ModuleNotFoundError as exc:  # a partial install: say so in one line
        if exc.name in ("planners.roadmap", "planners.roadmap.plot"):
            raise UserError(f"--roadmap {path}: drawing a roadmap needs planners.roadmap.plot, which is not "
                            "installed") from None
        raise
    roadmap = load_roadmap(path, world)
    route = mission_path(world, roadmap)
    if route is None:
        print("sm2p map: note: no mission policy available: the roadmap is drawn without a mission path",
              file=sys.stderr)

    def draw(ax) -> None:
        plot.draw_roadmap(ax, roadmap, world, path=route)

    return draw


def load_roadmap(path: str, world):
    """The roadmap file, refused (UserError) when it was built for another terrain or other obstacles."""
    from planners.roadmap.roadmap import Roadmap
    from planners.roadmap.space import obstacles_hash

    expect = {"terrain_hash": world.terrain.content_hash(), "obstacles_hash": obstacles_hash(world.obstacles)}
    try:
        return Roadmap.load(path, expect=expect)
    except UserError as exc:
        raise UserError(f"--roadmap {exc}") from None


def mission_path(world, roadmap):
    """The route of the scenario's initial mission policy over `roadmap`, as [K, 2] (north, east) metres.

    The mission planner solves the scenario's SSP exactly on the roadmap and follows the most likely
    outcome of each `move` from the start vertex to the goal (planners.roadmap.mission.policy_route).
    Imported lazily: the map itself needs no planner.
    """
    from planners.roadmap.mission import policy_route

    vertices = policy_route(roadmap, world)
    return roadmap.positions[vertices, :2]
