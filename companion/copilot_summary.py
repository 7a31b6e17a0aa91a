"""The co-pilot's record of a run: its counters (CopilotStats), what the mission did (MissionRecord:
the victim the policy chose, the landing approach), the summary those make (run_summary) and the
file it is kept in (SummaryFile), rewritten while the run goes so that nothing is lost on a kill."""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planners.heli.approach import ApproachClock
from planners.heli.guide import reflects_victims

# A lockstep flight steps every few ms and the summary grows with the steps (decision_ms): written
# after every step it cost 3 ms a step. At most once a second then, always at the end and after a
# fault; a real-time flight (a step every 5 s) still writes it every step.
SUMMARY_EVERY_S = 1.0


@dataclass
class CopilotStats:
    advice_sent: int = 0
    steps_observed: int = 0
    gaps: int = 0
    faults: int = 0
    replans: int = 0
    takeoffs: int = 0
    reboots: int = 0
    outside_map_steps: int = 0
    fallback_errors: int = 0       # exceptions inside the fault path itself (the advice fell back to HOLD)
    pickups: list = field(default_factory=list)
    repairs: list = field(default_factory=list)   # ABT's repair report of each zone change applied to a tree
    planning_ms: list = field(default_factory=list)
    # Per step: the planning done between the observation and the advice (a fresh tree's budget, a thin
    # root's top-up), which the advice waits for by design; `sm2p bench companion` subtracts it.
    decision_ms: dict = field(default_factory=dict)
    episodes: list = field(default_factory=list)
    update_ms: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    param_changes: list = field(default_factory=list)


class MissionRecord:
    """What every run reports of the mission: the victim the mission policy heads for after the last
    victim list came in, and the landing approach's length (from the reported positions)."""

    def __init__(self, world) -> None:
        self.approach = ApproachClock(world)
        self.victim_chosen: str | None = None
        self._choice_pending = True      # record the policy's victim at the next decision

    def new_victim_list(self) -> None:
        self._choice_pending = True

    def observe(self, obs, mission_action, guide, victims) -> None:
        """A decision's mission action. The victim is read from a policy that knows the last list
        (the mission planner replans beside the loop)."""
        if self._choice_pending and mission_action.victim is not None and \
                reflects_victims(guide, mission_action):
            self.victim_chosen = victims[mission_action.victim].name
            self._choice_pending = False
        self.approach.observe(obs.step, obs.vector, mission_action)

    def touchdown(self, step: int) -> None:
        self.approach.touchdown(step)


@dataclass(frozen=True)
class SummaryInputs:
    """Everything the summary reads, each from its owner."""
    config: object                 # companion.copilot.CopilotConfig
    options: object                # the planning options now (parameters may have changed them)
    advice_every: int
    stats: CopilotStats
    rejected: dict                 # telemetry rejected: reason -> count
    link: object                   # companion.link.CompanionLink
    victims: tuple
    zone_names: list
    guide: object                  # the agent's mission guide (None without an agent)
    record: MissionRecord
    # Advice the planner's rules changed (MissionAgent.shield_overrides, .risk_overrides), in the
    # agent of the summary's time: {"no_fly_zone_shield": n, "deviation_risk": m}.
    advice_overrides: dict = field(default_factory=dict)


def _settings(run: SummaryInputs) -> dict:
    o, config = run.options, run.config
    return {"seed": config.seed, "budget_s": o.budget_s, "episodes": o.budget_episodes,
            "particles": o.belief.num_particles, "lockstep": config.lockstep,
            "region": o.region_mode, "deviation_model": o.belief.deviation_prob,
            "guide": o.guide_kind, "mission_solver": o.mission_solver, "advice_every": run.advice_every}


def _counts(s: CopilotStats) -> dict:
    mean = (lambda xs: round(float(np.mean(xs)), 3) if xs else None)
    return {"advice_sent": s.advice_sent, "steps_observed": s.steps_observed, "gaps": s.gaps, "faults": s.faults,
            "replans": s.replans, "takeoffs": s.takeoffs, "reboots": s.reboots,
            "outside_map_steps": s.outside_map_steps, "fallback_errors": s.fallback_errors, "pickups": s.pickups,
            "repairs": s.repairs,
            "mean_planning_ms": mean(s.planning_ms), "mean_episodes_per_step": mean(s.episodes),
            "mean_belief_update_ms": mean(s.update_ms)}


def _mission_report(run: SummaryInputs) -> dict:
    o, guide = run.options, run.guide
    roadmap = o.guide_kind == "roadmap"
    return {"guide": o.guide_kind, "roadmap": o.roadmap_label if roadmap else None,
            "roadmap_seed": int(o.roadmap.config.seed) if roadmap and o.roadmap is not None else None,
            "mission_solver": o.mission_solver if roadmap else None, "region": o.region_mode,
            "policy_versions": int(getattr(guide, "policy_version", 0)), "victim_chosen": run.record.victim_chosen,
            "approach_steps": run.record.approach.steps, "advice_overrides": dict(run.advice_overrides)}


def run_summary(run: SummaryInputs) -> dict:
    """The run's summary (the JSON file's keys in this order)."""
    s, link, faults = run.stats, run.link, run.config.worker_faults
    return {"config": _settings(run), "param_changes": s.param_changes, **_counts(s),
            "telemetry_rejected": dict(run.rejected),
            "decision_ms": {str(k): v for k, v in s.decision_ms.items()},
            "interval_results": {str(k): v for k, v in link.interval_results.items()},
            "autopilot": list(link.autopilot) if link.autopilot else None,
            "victims": [v.name for v in run.victims], "zones": run.zone_names,
            **_mission_report(run),
            "link": link.statistics(), "warnings": s.warnings[-20:], "link_events": link.events[-50:],
            **({"fault_injection": faults.report()} if faults else {})}


class SummaryFile:
    """The summary's file (None: not kept), replaced whole (written beside it, then renamed)."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self._written = -math.inf      # time.monotonic() of the last summary written

    def due(self, force: bool) -> bool:
        """Whether to write now (always when forced; else at most every SUMMARY_EVERY_S); a write
        counts from here."""
        if self.path is None:
            return False
        now = time.monotonic()
        if not force and now - self._written < SUMMARY_EVERY_S:
            return False
        self._written = now
        return True

    def write(self, summary: dict) -> None:
        tmp = Path(str(self.path) + ".tmp")
        tmp.write_text(json.dumps(summary, indent=1) + "\n")
        tmp.replace(self.path)
