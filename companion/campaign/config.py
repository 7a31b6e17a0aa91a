"""A campaign's settings, its run keys, and the configuration its folder is bound to.

A run is (scenario, graph, run seed, planning budget, region rule). Its key names all five, e.g.
`s2-g3-r17-1s-mass` (scenario 2, roadmap seed 3, run seed 17, 1 s a step, the mass rule) or
`s1-g0-r4-200ep-mean` (200 ABT episodes a step). A graph is a roadmap seed (the paper's graphs 1-10 are
seeds 0-9); a run seed is the `--seed` of `sm2p plan --runs 1` / `sm2p fly` that flies the same run.

Everything else that changes a run's result -- how it is flown (--via), the terrain (its file's
content hash), the guide, the mission solver, the particles, the step limit -- is the folder's
configuration, written once to DIR/campaign.json: a later campaign in the same folder must have the
same configuration (it may add scenarios, graphs, runs, budgets or region rules).
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

from scenarios.cli_types import output_dir
from scenarios.errors import UserError

SCHEMA = "sm2p.campaign/1"
SCENARIOS = ("1", "2", "3")
REGIONS = ("mass", "mean")
VIAS = ("model", "mavlink")


@dataclass(frozen=True, order=True)
class Budget:
    """Planning per step: `seconds` of wall time, or a fixed number of ABT `episodes` (reproducible)."""
    kind: str            # "s" | "ep"
    value: float

    @property
    def label(self) -> str:
        return f"{self.value:g}s" if self.kind == "s" else f"{int(self.value)}ep"

    @property
    def seconds(self) -> float | None:
        return self.value if self.kind == "s" else None

    @property
    def episodes(self) -> int | None:
        return int(self.value) if self.kind == "ep" else None

    def flags(self) -> list[str]:
        return ["--budget", f"{self.value:g}"] if self.kind == "s" else ["--episodes", str(int(self.value))]

    @classmethod
    def from_label(cls, label: str) -> "Budget":
        if label.endswith("ep"):
            return cls("ep", float(int(label[:-2])))
        return cls("s", float(label[:-1]))


@dataclass(frozen=True)
class Settings:
    """The folder's configuration: what changes a run's result besides its key."""
    via: str = "model"
    guide: str = "roadmap"
    mission_solver: str = "sweep"
    particles: int = 2000
    max_steps: int | None = None
    terrain: str | None = None           # absolute path of the terrain file (None: the scenario's / embedded)
    terrain_sha256: str | None = None    # its content
    # The SITL's pilot (--via mavlink): another action than advised, the previous step's advice.
    pilot_deviation: float = 0.0
    pilot_delay: float = 0.0
    # The companion's belief and planner expect the pilot to fly another action with this probability
    # (--via mavlink; `sm2p fly --deviation-model`, 0.1 by default).
    deviation_model: float = 0.1

    def to_dict(self) -> dict:
        return asdict(self)

    def differences(self, other: dict) -> list[str]:
        """What differs from a folder's configuration; a key the folder predates has its default."""
        mine, defaults = self.to_dict(), Settings().to_dict()
        return [f"{k}: {other.get(k, defaults[k])!r} there, {mine[k]!r} here" for k in mine
                if other.get(k, defaults[k]) != mine[k]]


@dataclass(frozen=True)
class RunSpec:
    """One run, as a worker receives it."""
    key: str
    scenario: str
    graph: int
    run_seed: int
    budget: Budget
    region: str
    settings: Settings
    out_dir: str                          # the campaign folder (flights of --via mavlink go below it)


def run_key(scenario: str, graph: int, run_seed: int, budget: Budget, region: str) -> str:
    return f"s{scenario}-g{graph}-r{run_seed}-{budget.label}-{region}"


@dataclass(frozen=True)
class Plan:
    """What a `sm2p campaign` command asks for."""
    scenarios: tuple[str, ...]
    graphs: int
    runs: int
    seed: int
    budgets: tuple[Budget, ...]
    regions: tuple[str, ...]
    settings: Settings
    out_dir: Path
    workers: int | None = None
    scheduler: str | None = None
    extra: dict = field(default_factory=dict)

    def specs(self) -> list[RunSpec]:
        """Every run of the plan, run seed outermost, so that a partial campaign covers every cell."""
        out = []
        for r in range(self.seed, self.seed + self.runs):
            for s in self.scenarios:
                for g in range(self.graphs):
                    for b in self.budgets:
                        for region in self.regions:
                            out.append(RunSpec(run_key(s, g, r, b, region), s, g, r, b, region, self.settings,
                                               str(self.out_dir)))
        return out


# ----- parsing the flags ------------------------------------------------------------------------
def _split(text: str, flag: str) -> list[str]:
    items = [t.strip() for t in str(text).split(",")]
    if not items or any(not t for t in items):
        raise UserError(f"{flag} {text}: expected a comma-separated list")
    if len(set(items)) != len(items):
        raise UserError(f"{flag} {text}: a value appears twice")
    return items


def parse_scenarios(text: str) -> tuple[str, ...]:
    items = _split(text, "--scenarios")
    bad = [t for t in items if t not in SCENARIOS]
    if bad:
        raise UserError(f"--scenarios {text}: {bad[0]!r} is not one of the paper's scenarios 1, 2, 3")
    return tuple(items)


def parse_budgets(budget: float | None, budgets: str | None, episodes: str | None) -> tuple[Budget, ...]:
    given = [f for f, v in (("--budget", budget), ("--budgets", budgets), ("--episodes", episodes)) if v is not None]
    if len(given) > 1:
        raise UserError(f"{given[1]}: use one of --budget, --budgets and --episodes")
    if episodes is not None:
        out = []
        for t in _split(episodes, "--episodes"):
            try:
                e = int(t)
            except ValueError:
                raise UserError(f"--episodes {episodes}: {t!r} is not a whole number") from None
            if e <= 0:
                raise UserError(f"--episodes {episodes}: must be positive")
            out.append(Budget("ep", float(e)))
        return tuple(out)
    texts = _split(budgets, "--budgets") if budgets is not None else [str(1.0 if budget is None else budget)]
    out = []
    for t in texts:
        flag = "--budgets" if budgets is not None else "--budget"
        try:
            s = float(t)
        except ValueError:
            raise UserError(f"{flag} {t}: expected seconds per step") from None
        if not (s > 0 and s < float("inf")):
            raise UserError(f"{flag} {t}: must be a positive number of seconds")
        out.append(Budget("s", s))
    return tuple(out)


def parse_regions(text: str) -> tuple[str, ...]:
    items = _split(text, "--region")
    bad = [t for t in items if t not in REGIONS]
    if bad:
        raise UserError(f"--region {text}: {bad[0]!r} is not mass or mean")
    return tuple(items)


def parse_pilot(args) -> dict:
    """The SITL pilot's probabilities (--via mavlink only: the model loop flies the advice as given)."""
    pilot = {"pilot_deviation": getattr(args, "pilot_deviation", 0.0) or 0.0,
             "pilot_delay": getattr(args, "pilot_delay", 0.0) or 0.0}
    for key, p in pilot.items():
        flag = "--" + key.replace("_", "-")
        if not 0.0 <= p <= 1.0:
            raise UserError(f"{flag} {p:g}: a probability must be within [0, 1]")
        if p > 0 and args.via != "mavlink":
            raise UserError(f"{flag}: only with --via mavlink (the SITL's pilot; --via model flies the advice as given)")
    model = getattr(args, "deviation_model", None)
    if model is not None:
        if not 0.0 <= model < 1.0:
            raise UserError(f"--deviation-model {model:g}: a probability must be within [0, 1)")
        if args.via != "mavlink":
            raise UserError("--deviation-model: only with --via mavlink (the model loop's pilot never deviates)")
        pilot["deviation_model"] = model
    return pilot


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def resolve_terrain(flag_value: str | None) -> tuple[str | None, str | None]:
    """(absolute path, content hash) of the terrain every run flies: --terrain, else $SM2P_TERRAIN, else
    None (each scenario's own source, the embedded terrain for the shipped ones)."""
    value, source = (flag_value, "--terrain") if flag_value else (os.environ.get("SM2P_TERRAIN"), "SM2P_TERRAIN")
    if not value:
        return None, None
    p = Path(value)
    if not p.is_file():
        raise UserError(f"{source} {value}: file not found")
    try:
        return str(p.resolve()), file_sha256(p)
    except OSError as exc:
        raise UserError(f"{source} {value}: cannot read ({exc.strerror})") from None


def plan_from_args(args) -> Plan:
    scenarios = parse_scenarios(args.scenarios)
    if args.graphs < 1 or args.runs < 1:
        raise UserError("--graphs/--runs: must be positive")
    if args.guide == "straight" and args.graphs != 1:
        raise UserError(f"--graphs {args.graphs}: the straight-line guide has no roadmap; use --graphs 1")
    if args.workers is not None and args.scheduler is not None:
        raise UserError("--scheduler: use either --workers (a local cluster) or --scheduler (a running one)")
    budgets = parse_budgets(args.budget, args.budgets, args.episodes)
    terrain, sha = resolve_terrain(args.terrain)
    pilot = parse_pilot(args)
    settings = Settings(via=args.via, guide=args.guide, mission_solver=args.mission_solver,
                        particles=args.particles, max_steps=args.max_steps, terrain=terrain, terrain_sha256=sha,
                        **pilot)
    out = output_dir("--out", args.out)
    return Plan(scenarios, args.graphs, args.runs, args.seed, budgets, parse_regions(args.region), settings,
                out.resolve(), workers=args.workers, scheduler=args.scheduler)
