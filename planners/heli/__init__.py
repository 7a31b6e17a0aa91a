"""The helicopter trajectory planner: navigation and landing POMDPs (SPEC section 4) on the shared
model and world, the mission-guided compiled rollouts, the on-line planner with the paper's
parallel belief update, and the closed loop of `sm2p plan`.

The names below are imported on first use (PEP 562): importing a light submodule such as
`planners.heli.guide_args` must not load the compiled planner (seconds), or `sm2p companion` could not
be on the link within its first two seconds."""
import importlib

_HOME = {"HeliPOMDPConfig": "config", "HeliRewards": "config", "SteeringParams": "config",
         "GuideTable": "guide", "MissionAction": "guide", "MissionGuide": "guide",
         "HeliPOMDP": "problem", "ZoneChange": "problem",
         "StraightLineConfig": "straight_line", "StraightLineGuide": "straight_line"}

__all__ = sorted(_HOME)


def __getattr__(name: str):
    if name in _HOME:
        return getattr(importlib.import_module(f"planners.heli.{_HOME[name]}"), name)
    raise AttributeError(f"module 'planners.heli' has no attribute {name!r}")
