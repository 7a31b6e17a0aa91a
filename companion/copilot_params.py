"""The co-pilot's settings a ground station may set (the SM2P_* parameters of companion/params.py):
their values from the planning options, the co-pilot's own rule on a value, and what a set of changes
makes of the options. The parameter server (link thread) checks ranges; the decision loop takes the
changes at its next step and applies the effect (companion/copilot.py)."""
from __future__ import annotations

from dataclasses import dataclass, replace

from companion.params import GUIDES, REGIONS, SOLVERS


def param_values(options, advice_every: int, verbosity: int) -> dict:
    """name -> the value the parameter table publishes."""
    o = options
    return {"SM2P_BUDGET": float(o.budget_s or 0.0) if o.budget_episodes is None else 0.0,
            "SM2P_EPISODES": float(o.budget_episodes or 0), "SM2P_PARTICLES": float(o.belief.num_particles),
            "SM2P_REGION": float(REGIONS.index(o.region_mode)), "SM2P_DEV_MODEL": float(o.belief.deviation_prob),
            "SM2P_SOLVER": float(SOLVERS.index(o.mission_solver)), "SM2P_GUIDE": float(GUIDES.index(o.guide_kind)),
            "SM2P_ADV_RATE": float(advice_every), "SM2P_VERBOSE": float(verbosity)}


def check_param(name: str, value: float, options) -> str | None:
    """The companion's own rules for a parameter value (the range is params.py's)."""
    if name == "SM2P_GUIDE" and GUIDES[int(value)] == "roadmap" and options.roadmap is None:
        return "SM2P_GUIDE: no roadmap loaded (start with --guide roadmap)"
    return None


@dataclass(frozen=True)
class ParamEffect:
    """What a set of parameter changes does."""
    options: object               # the planning options (planners.heli.mission.MissionOptions) after
    advice_every: int             # the advice in words every N steps
    verbosity: int | None         # the link's STATUSTEXT verbosity (None: unchanged)
    rebuild: bool                 # region, solver or guide: the agent (guide and tree) is rebuilt
    reset: bool                   # the particle count: the planner restarts
    budget_s: float | None        # a new time budget (the heartbeat's stall limit follows it)


def param_effect(options, advice_every: int, changes: dict) -> ParamEffect:
    """The effect of `changes` (name -> value, each already checked) on the options and settings."""
    belief, rebuild, reset, verbosity = options.belief, False, False, None
    kw = {}
    for name, v in changes.items():
        if name == "SM2P_BUDGET" and v > 0:
            kw.update(budget_s=float(v), budget_episodes=None)
        elif name == "SM2P_EPISODES" and v > 0:
            kw.update(budget_episodes=int(v))
        elif name == "SM2P_PARTICLES":
            belief = replace(belief, num_particles=int(v))
            reset = True
        elif name == "SM2P_DEV_MODEL":
            belief = replace(belief, deviation_prob=float(v))
        elif name in ("SM2P_REGION", "SM2P_SOLVER", "SM2P_GUIDE"):
            kw.update(_choice(name, v))
            rebuild = True
        elif name == "SM2P_ADV_RATE":
            advice_every = int(v)
        elif name == "SM2P_VERBOSE":
            verbosity = int(v)
    return ParamEffect(replace(options, belief=belief, **kw), advice_every, verbosity, rebuild, reset,
                       kw.get("budget_s"))


def _choice(name: str, v: float) -> dict:
    """The option an enumerated parameter sets."""
    if name == "SM2P_REGION":
        return {"region_mode": REGIONS[int(v)]}
    if name == "SM2P_SOLVER":
        return {"mission_solver": SOLVERS[int(v)]}
    return {"guide_kind": GUIDES[int(v)]}


def stall_for_budget(link_config, budget_s: float):
    """The loop blocks a budget (twice on a fresh tree): the heartbeat's stall limit follows."""
    return replace(link_config, stall_s=max(link_config.stall_s, 3.0 * budget_s + 5.0))


def settings_text(changes: dict) -> str:
    """The changes as the STATUSTEXT says them: BUDGET=2, GUIDE=1."""
    return ", ".join(f"{k[5:]}={v:g}" for k, v in changes.items())


def change_record(changes: dict) -> dict:
    """The changes as the summary lists them."""
    return {"changes": {k: float(v) for k, v in changes.items()}}
