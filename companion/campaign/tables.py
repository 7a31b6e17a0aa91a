"""Tables 1-5 in the paper's layout and the failure analysis, from the records of DIR/runs.jsonl.

Table 1: per scenario, the success rate with its 95 % Wilson interval, the mean number of steps and the
mean total discounted reward with 95 % intervals (Student's t by default, or a percentile bootstrap).
The reward's headline column is the paper's (no landing bonus), ours (with the +10,000 of each landing)
beside it; the paper's own figures are in the adjacent columns with our difference (ours - paper,
percentage points for rates). Tables 2-4: the same per graph for scenarios 1, 2, 3 (graph g = roadmap
seed g - 1). Table 5: per graph, how often each victim was chosen in scenario 3, for each region rule
run. A row is made for every (budget, region rule) the folder holds, each named when there are several.
"""
from __future__ import annotations

import csv
import io
from collections import Counter, defaultdict
from pathlib import Path

from companion.campaign import paper
from companion.campaign.config import Budget
from companion.campaign.stats import mean_ci, wilson
from companion.campaign.store import write_atomic

CAUSES = ("terrain", "obstacle", "no_fly_zone", "landing_failed", "fuel", "step_limit")


def _budget_order(label: str):
    b = Budget.from_label(label)
    return (b.kind, b.value)


def variants(records) -> list[tuple[str, str]]:
    return sorted({(r["budget"], r["region"]) for r in records}, key=lambda v: (_budget_order(v[0]), v[1]))


def summary(records, method: str = "t") -> dict:
    n = len(records)
    k = sum(1 for r in records if r["success"])
    lo, hi = wilson(k, n)
    steps, steps_h = mean_ci([r["steps"] for r in records], method)
    rew, rew_h = mean_ci([r["discounted_reward"] for r in records], method)
    rwl, rwl_h = mean_ci([r["discounted_reward_with_landing"] for r in records], method)
    return {"runs": n, "successes": k, "success_rate": k / n if n else None, "success_lo": lo, "success_hi": hi,
            "mean_steps": steps, "steps_ci": steps_h, "mean_reward": rew, "reward_ci": rew_h,
            "mean_reward_with_landing": rwl, "reward_with_landing_ci": rwl_h}


def _with_paper(row: dict, ref) -> dict:
    if ref is None:
        row.update(paper_success_rate=None, success_diff_pp=None, paper_steps=None, paper_steps_ci=None,
                   steps_diff=None, paper_reward=None, paper_reward_ci=None, reward_diff=None)
        return row
    rate, steps, steps_h, rew, rew_h = ref
    row.update(paper_success_rate=rate / 100.0,
               success_diff_pp=None if row["success_rate"] is None else 100.0 * row["success_rate"] - rate,
               paper_steps=steps, paper_steps_ci=steps_h,
               steps_diff=None if row["mean_steps"] is None else row["mean_steps"] - steps,
               paper_reward=rew, paper_reward_ci=rew_h,
               reward_diff=None if row["mean_reward"] is None else row["mean_reward"] - rew)
    return row


def table1(records, method: str = "t") -> list[dict]:
    rows = []
    for budget, region in variants(records):
        for s in sorted({r["scenario"] for r in records}):
            sel = [r for r in records if r["scenario"] == s and r["budget"] == budget and r["region"] == region]
            if sel:
                rows.append(_with_paper({"scenario": s, "budget": budget, "region": region, **summary(sel, method)},
                                        paper.TABLE1.get(s)))
    return rows


def table_by_graph(records, scenario: str, method: str = "t") -> list[dict]:
    rows = []
    for budget, region in variants(records):
        for g in sorted({r["graph"] for r in records if r["scenario"] == scenario}):
            sel = [r for r in records if r["scenario"] == scenario and r["graph"] == g and r["budget"] == budget
                   and r["region"] == region]
            if sel:
                rows.append(_with_paper({"graph": g + 1, "roadmap_seed": g, "budget": budget, "region": region,
                                         **summary(sel, method)}, paper.BY_GRAPH.get(scenario, {}).get(g + 1)))
    return rows


def table5(records) -> list[dict]:
    """Scenario 3: per graph and region rule, how often each victim was chosen (Victim #3's share with
    its Wilson interval, the paper's beside it)."""
    s3 = [r for r in records if r["scenario"] == "3"]
    names = sorted({str(r.get("victim_chosen")) for r in s3})
    rows = []
    for budget, region in variants(s3):
        for g in sorted({r["graph"] for r in s3}):
            sel = [r for r in s3 if r["graph"] == g and r["budget"] == budget and r["region"] == region]
            if not sel:
                continue
            counts = Counter(str(r.get("victim_chosen")) for r in sel)
            k3 = counts.get("Victim #3", 0)
            lo, hi = wilson(k3, len(sel))
            ref = paper.TABLE5.get(g + 1)
            rows.append({"graph": g + 1, "roadmap_seed": g, "budget": budget, "region": region, "runs": len(sel),
                         **{f"chosen {n}": counts.get(n, 0) for n in names},
                         "victim3_rate": k3 / len(sel), "victim3_lo": lo, "victim3_hi": hi,
                         "paper_victim3_rate": None if ref is None else ref / 100.0,
                         "victim3_diff_pp": None if ref is None else 100.0 * k3 / len(sel) - ref})
    return rows


def failures(records) -> tuple[list[dict], list[dict]]:
    """(causes per scenario and variant, one row per failed run with the command that replays it)."""
    fails = [r for r in records if not r["success"]]
    by = defaultdict(Counter)
    for r in fails:
        by[(r["scenario"], r["budget"], r["region"])][r["cause"]] += 1
    extra = sorted({r["cause"] for r in fails} - set(CAUSES))
    counts = []
    for (s, b, region), c in sorted(by.items(), key=lambda kv: (kv[0][0], _budget_order(kv[0][1]), kv[0][2])):
        runs = sum(1 for r in records if r["scenario"] == s and r["budget"] == b and r["region"] == region)
        counts.append({"scenario": s, "budget": b, "region": region, "runs": runs, "failures": sum(c.values()),
                       **{cause: c.get(cause, 0) for cause in (*CAUSES, *extra)}})
    runs = [{"key": r["key"], "scenario": r["scenario"], "graph": r["graph"] + 1, "run_seed": r["run_seed"],
             "budget": r["budget"], "region": r["region"], "cause": r["cause"], "detail": r.get("detail"),
             "steps": r["steps"], "replay": r.get("replay")}
            for r in sorted(fails, key=lambda r: r["key"])]
    return counts, runs


# ----- formatting -------------------------------------------------------------------------------
def _pct(x) -> str:
    return "–" if x is None else f"{100 * x:.1f} %"


def _num(x, nd: int = 1) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


def _pm(m, h, nd: int = 1) -> str:
    if m is None:
        return "–"
    return f"{m:.{nd}f}" if h is None else f"{m:.{nd}f} ± {h:.{nd}f}"


def _diff(x, nd: int = 1, unit: str = "") -> str:
    return "–" if x is None else f"{x:+.{nd}f}{unit}"


def _vary(rows) -> list[str]:
    return [c for c in ("budget", "region") if len({r[c] for r in rows}) > 1]


def _md(header: list[str], lines: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    out += ["| " + " | ".join(str(c) for c in line) + " |" for line in lines]
    return "\n".join(out) + "\n"


def results_md(rows: list[dict], first: str, first_name: str) -> str:
    vary = _vary(rows) if rows else []
    header = [first_name, *vary, "runs", "Success rate (95 % CI)", "paper", "Δ", "Avg. num steps ± 95 % CI",
              "paper", "Δ", "Avg. total discounted reward ± 95 % CI", "paper", "Δ", "with landing bonus ± 95 % CI"]
    lines = []
    for r in rows:
        rate = f"{_pct(r['success_rate'])} ({100 * r['success_lo']:.1f}–{100 * r['success_hi']:.1f})"
        lines.append([r[first], *[r[c] for c in vary], r["runs"], rate, _pct(r["paper_success_rate"]),
                      _diff(r["success_diff_pp"], 1, " pp"), _pm(r["mean_steps"], r["steps_ci"]),
                      _pm(r["paper_steps"], r["paper_steps_ci"], 2), _diff(r["steps_diff"]),
                      _pm(r["mean_reward"], r["reward_ci"]), _pm(r["paper_reward"], r["paper_reward_ci"], 2),
                      _diff(r["reward_diff"]), _pm(r["mean_reward_with_landing"], r["reward_with_landing_ci"])])
    return _md(header, lines)


def table5_md(rows: list[dict]) -> str:
    if not rows:
        return "No scenario 3 runs.\n"
    vary = _vary(rows)
    victims = sorted({k for r in rows for k in r if k.startswith("chosen ")})
    header = ["Graph", *vary, "runs", *[v.replace("chosen ", "") for v in victims],
              "Victim #3 pickup (95 % CI)", "paper", "Δ"]
    lines = [[r["graph"], *[r[c] for c in vary], r["runs"], *[r.get(v, 0) for v in victims],
              f"{_pct(r['victim3_rate'])} ({100 * r['victim3_lo']:.1f}–{100 * r['victim3_hi']:.1f})",
              _pct(r["paper_victim3_rate"]), _diff(r["victim3_diff_pp"], 1, " pp")] for r in rows]
    return _md(header, lines)


def failures_md(counts: list[dict], runs: list[dict]) -> str:
    if not counts:
        return "No failed runs.\n"
    causes = [k for k in counts[0] if k not in ("scenario", "budget", "region", "runs", "failures")]
    text = _md(["Scenario", "budget", "region", "runs", "failures", *causes],
               [[c["scenario"], c["budget"], c["region"], c["runs"], c["failures"], *[c[k] for k in causes]]
                for c in counts])
    text += "\n" + _md(["run", "cause", "detail", "step", "replay"],
                       [[r["key"], r["cause"], (r["detail"] or "").replace("|", "/"), r["steps"],
                         f"`{r['replay']}`"] for r in runs])
    return text


def to_csv(rows: list[dict]) -> str:
    if not rows:
        return ""
    cols = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})
    return buf.getvalue()


TITLES = {
    "table1": "Table 1: success rate, average number of steps and average total discounted reward per scenario",
    "table2": "Table 2: results for Scenario 1 per mission planner graph",
    "table3": "Table 3: results for Scenario 2 per mission planner graph",
    "table4": "Table 4: results for Scenario 3 per mission planner graph",
    "table5": "Table 5: how often each victim was picked in Scenario 3, per mission planner graph",
    "failures": "Failure analysis: causes per scenario, and each failed run with the command that replays it",
}


def settings_line(settings: dict) -> str:
    """The folder's configuration in one line (what every run shares besides its key)."""
    if settings.get("via") == "mavlink":
        pilot = (f"pilot: another action w.p. {settings.get('pilot_deviation', 0.0):g}, the previous advice w.p. "
                 f"{settings.get('pilot_delay', 0.0):g}; the companion expects another action w.p. "
                 f"{settings.get('deviation_model', 0.1):g}")
    else:
        pilot = "the advice flown as given"
    terrain = settings.get("terrain") or "each scenario's own (embedded for the shipped ones)"
    return (f"Configuration: via {settings.get('via')}, guide {settings.get('guide')}, mission solver "
            f"{settings.get('mission_solver')}, {settings.get('particles')} particles, terrain {terrain}, {pilot}.")


def write_all(records, out_dir: Path, method: str = "t") -> dict[str, str]:
    """Every table as DIR/<name>.md and DIR/<name>.csv, and DIR/report.md with all of them; returns the
    Markdown by name."""
    out_dir = Path(out_dir)
    md, csvs = {}, {}
    t1 = table1(records, method)
    md["table1"], csvs["table1"] = results_md(t1, "scenario", "Scenario"), to_csv(t1)
    for name, s in (("table2", "1"), ("table3", "2"), ("table4", "3")):
        rows = table_by_graph(records, s, method)
        md[name] = results_md(rows, "graph", "Graph") if rows else f"No scenario {s} runs.\n"
        csvs[name] = to_csv(rows)
    t5 = table5(records)
    md["table5"], csvs["table5"] = table5_md(t5), to_csv(t5)
    counts, runs = failures(records)
    md["failures"] = failures_md(counts, runs)
    csvs["failures"], csvs["failed_runs"] = to_csv(counts), to_csv(runs)
    for name, text in md.items():
        write_atomic(out_dir / f"{name}.md", f"## {TITLES[name]}\n\n{text}")
    for name, text in csvs.items():
        write_atomic(out_dir / f"{name}.csv", text)
    ci = "Student's t" if method == "t" else "percentile bootstrap (10,000 resamples)"
    report = [f"# Campaign: {len(records)} runs\n",
              f"Intervals: 95 %; Wilson for rates, {ci} for means. The paper's figures: 10 graphs x 100 runs, "
              f"5 s a step (graph g = roadmap seed g - 1). Δ = ours - paper.\n"]
    if records:
        report.append(settings_line(records[0].get("settings") or {}) + "\n")
    report += [f"## {TITLES[name]}\n\n{md[name]}" for name in md]
    write_atomic(out_dir / "report.md", "\n".join(report))
    return md
