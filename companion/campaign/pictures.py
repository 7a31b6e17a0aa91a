"""The campaign's pictures (PNG, matplotlib, written atomically):

    success_vs_budget.png  success rate against the planning budget, 95 % Wilson intervals (several budgets)
    steps.png              histograms of the steps of each scenario, successes and failures stacked
    failure_causes.png     failures by cause, per scenario
    tracks_s<N>.png        every run's flown track over scenario N's map: successes green, failures red,
                           the last point of a failure marked with a cross
"""
from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from companion.campaign.config import Budget
from companion.campaign.stats import wilson
from companion.campaign.tables import CAUSES
from scenarios.atomic import atomic_write


def _save(fig, path: Path, dpi: int = 110) -> Path:
    try:
        with atomic_write(path, "wb") as fh:
            fig.savefig(fh, dpi=dpi, format="png")
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)
    return path


def success_vs_budget(records, out: Path) -> Path | None:
    import matplotlib.pyplot as plt

    budgets = sorted({r["budget"] for r in records}, key=lambda b: (Budget.from_label(b).kind, Budget.from_label(b).value))
    if len(budgets) < 2:
        return None
    kinds = {Budget.from_label(b).kind for b in budgets}
    fig, axes = plt.subplots(1, len(kinds), figsize=(6.5 * len(kinds), 4.2), squeeze=False)
    for ax, kind in zip(axes[0], sorted(kinds)):
        for s in sorted({r["scenario"] for r in records}):
            for region in sorted({r["region"] for r in records}):
                xs, ys, lo, hi = [], [], [], []
                for b in budgets:
                    bb = Budget.from_label(b)
                    if bb.kind != kind:
                        continue
                    sel = [r for r in records if r["scenario"] == s and r["budget"] == b and r["region"] == region]
                    if not sel:
                        continue
                    k = sum(r["success"] for r in sel)
                    a, c = wilson(k, len(sel))
                    xs.append(bb.value)
                    ys.append(k / len(sel))
                    lo.append(k / len(sel) - a)
                    hi.append(c - k / len(sel))
                if xs:
                    ax.errorbar(xs, ys, yerr=[lo, hi], marker="o", capsize=3, label=f"scenario {s} ({region})")
        ax.set_xscale("log")
        ax.set_xlabel("planning seconds per step" if kind == "s" else "ABT episodes per step")
        ax.set_ylabel("success rate (95 % Wilson interval)")
        ax.set_ylim(0, 1.05)
        ax.axhline(0.97, color="grey", lw=0.8, ls="--")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Success against planning budget")
    fig.tight_layout()
    return _save(fig, out / "success_vs_budget.png")


def steps_histograms(records, out: Path) -> Path:
    import matplotlib.pyplot as plt

    scen = sorted({r["scenario"] for r in records})
    fig, axes = plt.subplots(1, max(1, len(scen)), figsize=(4.6 * max(1, len(scen)), 3.6), squeeze=False)
    for ax, s in zip(axes[0], scen):
        ok = [r["steps"] for r in records if r["scenario"] == s and r["success"]]
        bad = [r["steps"] for r in records if r["scenario"] == s and not r["success"]]
        allv = ok + bad
        bins = np.linspace(min(allv), max(allv) + 1, min(30, max(2, len(set(allv)) + 1)))
        ax.hist([ok, bad], bins=bins, stacked=True, color=["tab:green", "tab:red"],
                label=[f"success ({len(ok)})", f"failure ({len(bad)})"])
        ax.set_title(f"scenario {s}")
        ax.set_xlabel("steps")
        ax.set_ylabel("runs")
        ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, out / "steps.png")


def failure_causes(records, out: Path) -> Path:
    import matplotlib.pyplot as plt

    scen = sorted({r["scenario"] for r in records})
    fails = [r for r in records if not r["success"]]
    causes = list(CAUSES) + sorted({r["cause"] for r in fails} - set(CAUSES))
    fig, ax = plt.subplots(figsize=(7, 3.8))
    x = np.arange(len(scen))
    bottom = np.zeros(len(scen))
    for cause in causes:
        c = Counter(r["scenario"] for r in fails if r["cause"] == cause)
        h = np.array([c.get(s, 0) for s in scen], dtype=float)
        if h.any():
            ax.bar(x, h, bottom=bottom, label=cause.replace("_", " "))
            bottom += h
    ax.set_xticks(x, [f"scenario {s}" for s in scen])
    ax.set_ylabel("failed runs")
    totals = Counter(r["scenario"] for r in records)
    ax.set_title("Failure causes (" + ", ".join(f"{s}: {int(b)} of {totals[s]}" for s, b in zip(scen, bottom)) + ")")
    if not fails:
        ax.text(0.5, 0.5, "no failures", transform=ax.transAxes, ha="center", va="center")
    else:
        ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, out / "failure_causes.png")


def tracks(records, world, scenario: str, out: Path) -> Path:
    """Every run's track over the map (axes: east, north metres)."""
    from scenarios.map_picture import draw_map

    sel = [r for r in records if r["scenario"] == scenario and r.get("track")]

    def overlay(ax):
        for r in sorted(sel, key=lambda r: r["success"], reverse=True):   # failures drawn on top
            t = np.asarray(r["track"], dtype=float)
            colour = "tab:green" if r["success"] else "tab:red"
            ax.plot(t[:, 1], t[:, 0], color=colour, lw=0.7, alpha=0.55, zorder=20)
            if not r["success"] and r.get("fail_point"):
                ax.plot(r["fail_point"][1], r["fail_point"][0], "x", color="darkred", ms=7, mew=2, zorder=21)

    n_ok = sum(r["success"] for r in sel)
    fig = draw_map(world, overlays=[overlay],
                   title=f"Scenario {scenario}: {len(sel)} tracks, {n_ok} successes (green), "
                         f"{len(sel) - n_ok} failures (red, x where they ended)")
    return _save(fig, out / f"tracks_s{scenario}.png", dpi=100)


def write_all(records, out_dir: Path, world_for=None) -> list[Path]:
    """All pictures; `world_for(scenario)` gives the world the tracks are drawn over (None: no tracks)."""
    import matplotlib

    matplotlib.use("Agg")
    out_dir = Path(out_dir)
    if not records:
        return []
    paths = [success_vs_budget(records, out_dir), steps_histograms(records, out_dir),
             failure_causes(records, out_dir)]
    if world_for is not None:
        for s in sorted({r["scenario"] for r in records}):
            paths.append(tracks(records, world_for(s), s, out_dir))
    return [p for p in paths if p is not None]
