"""The `sm2p` console entry point.

Each layer contributes its own subcommands through a `commands` module with
`register(subparsers, bench)`: the dispatcher only knows the module names, so the layers keep their
one-way dependencies (scenarios <- planners <- companion; sim_bridge uses scenarios) and this file
never grows with their options. Modules are imported lazily so `sm2p --help` stays fast.
"""
from __future__ import annotations

import argparse
import atexit
import importlib
import os
import sys
import threading

from companion.mavlink.errors import InputError
from scenarios.errors import UserError

COMMAND_MODULES = (
    "scenarios.commands",
    "planners.commands",
    "sim_bridge.commands",
    "companion.commands",
    "companion.report.commands",
)

EXIT_OK = 0
EXIT_USAGE = 2


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line naming the flag, with exit code 2."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="sm2p", description="SM2P co-pilot companion for Helicopter EMS.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    sub.required = True
    bench_parser = sub.add_parser("bench", help="performance benchmarks; each prints one JSON line")
    bench = bench_parser.add_subparsers(dest="bench_target", metavar="TARGET", parser_class=OneLineParser)
    bench.required = True
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # a layer that has no commands yet
                continue
            raise
        module.register(sub, bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    return _dispatch(argv)[0]


def _dispatch(argv: list[str] | None) -> tuple[int, bool]:
    """(exit code, whether the command asked to end its process without the interpreter's teardown)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    quick = bool(getattr(args, "exit_without_teardown", False))
    try:
        code = args.func(args)
    except (UserError, InputError) as exc:  # the world model's and the MAVLink layer's: one line each
        print(f"sm2p {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE, quick
    except KeyboardInterrupt:
        print(f"sm2p {args.command}: interrupted", file=sys.stderr)
        return 130, quick
    return (EXIT_OK if code is None else int(code)), quick


def console() -> None:
    """The `sm2p` program. A command that has closed everything it wrote when it returns (`fly`, `sitl`:
    `set_defaults(exit_without_teardown=True)`) ends its process at once: the interpreter's teardown of a
    thousand modules and numba's compiled libraries took 0.3-0.4 s a flight, a tenth of a campaign
    flight's start-up. The atexit handlers still run; only with no other thread left (else the normal way,
    which joins them)."""
    code, quick = _dispatch(None)
    if quick and threading.active_count() == 1:
        run_exit_handlers = getattr(atexit, "_run_exitfuncs", None)
        if run_exit_handlers is not None:
            run_exit_handlers()
            for stream in (sys.stdout, sys.stderr):
                try:
                    stream.flush()
                except (OSError, ValueError):   # a reader gone, a stream closed: nothing left to keep
                    pass
            os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    console()
