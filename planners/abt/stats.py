"""What ABT reports about its own work (for logs, benches and the README's numbers)."""
from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass
class ImproveReport:
    episodes: int = 0
    model_steps: int = 0        # generative-model steps, tree and rollout together
    rollout_steps: int = 0
    seconds: float = 0.0
    max_depth: int = 0          # deepest episode below the root (tree part)
    mean_depth: float = 0.0

    @property
    def sims_per_s(self) -> float:
        return self.model_steps / self.seconds if self.seconds > 0 else 0.0

    @property
    def episodes_per_s(self) -> float:
        return self.episodes / self.seconds if self.seconds > 0 else 0.0


@dataclass
class UpdateReport:
    found_child: bool
    episodes_kept: int          # episodes that pass through the new root
    particles_from_tree: int
    particles_replenished: int
    replenish_attempts: int
    deprived: bool              # no usable particle: call reset_root() with an external belief
    used_fallback: bool         # fallback particles were used because of deprivation
    particles_from_filter: int = 0  # root states drawn from the planner's own filter (belief_particles)


@dataclass
class RepairReport:
    episodes_total: int
    episodes_affected: int
    model_steps: int
    seconds: float
    rebuilt: bool


@dataclass
class ABTStats:
    episodes_total: int = 0
    model_steps_total: int = 0
    rollout_steps_total: int = 0
    planning_seconds_total: float = 0.0
    updates: int = 0
    deprivations: int = 0
    repairs: int = 0
    rebuilds: int = 0
    compactions: int = 0
    last_improve: ImproveReport | None = None

    def as_dict(self) -> dict:
        out = asdict(self)
        if self.last_improve is not None:
            out["last_improve"]["sims_per_s"] = self.last_improve.sims_per_s
            out["last_improve"]["episodes_per_s"] = self.last_improve.episodes_per_s
        out["sims_per_s"] = (self.model_steps_total / self.planning_seconds_total
                             if self.planning_seconds_total > 0 else 0.0)
        return out
