"""`sm2p` subcommands of the scenarios layer: `sm2p bench world` (scenarios/bench_world.py).

`register(subparsers, bench)` is called by companion/cli.py. `sm2p map` draws the world's picture
(scenarios/map_picture.py) but is registered by the planners layer (planners/map_command.py), because
it can draw a roadmap and its mission route on top, and this layer imports no planner.
"""
from __future__ import annotations


def register(subparsers, bench) -> None:
    from scenarios.bench_world import register_bench

    register_bench(bench)
