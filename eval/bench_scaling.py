"""How plan_segment scales with the team: median time and expansions for 5 to 40 robots.

    python eval/bench_scaling.py [--robots 5 10 15 20 30 40] [--trials 20] [--humans 15]
                                 [--out eval/results/bench_scaling.json]

For every robot count: the trials of ``eval/bench_cbs.py`` (empty map, random walkers
predicted perfectly, robots at rest with goals 7-12 m away), the default PlanConfig, programs
compiled first by a crossing that needs the search (compile time reported apart). Writes the
JSON (machine, load before and after, a row per robot count) and a plot of median and p95
wall time and median expansions against the robot count (``bench_scaling.png`` beside it).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import bench_cbs  # noqa: E402
import common  # noqa: E402
from mrrd_jax.config import PlanConfig  # noqa: E402
from mrrd_jax.planner import load_planner  # noqa: E402


def plot(rows: list[dict], path: Path, machine: str) -> None:
    robots = [r["robots"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ax.plot(robots, [r["wall_s_median"] for r in rows], "o-", label="median")
    ax.plot(robots, [r["wall_s_p95"] for r in rows], "s--", label="p95")
    ax.set_xlabel("robots")
    ax.set_ylabel("plan_segment wall time (s)")
    ax.grid(alpha=0.3)
    twin = ax.twinx()
    twin.bar(robots, [r["expansions_median"] for r in rows], width=1.5, alpha=0.25, color="gray",
             label="median expansions")
    twin.set_ylabel("CBS expansions (median)")
    lines, labels = ax.get_legend_handles_labels()
    bars, bar_labels = twin.get_legend_handles_labels()
    ax.legend(lines + bars, labels + bar_labels, loc="upper left")
    ax.set_title(f"plan_segment vs team size\n{machine}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, nargs="+", default=[5, 10, 15, 20, 30, 40])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--humans", type=int, default=15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", default=None)
    ap.add_argument("--out", default=str(common.RESULTS / "bench_scaling.json"))
    ap.add_argument("--plot-only", action="store_true", help="redraw the plot from an existing --out JSON")
    args = ap.parse_args(argv)
    if args.plot_only:
        result = json.loads(Path(args.out).read_text())
        plot(result["rows"], Path(args.out).with_suffix(".png"), common.describe_machine(result["machine"]))
        return result
    machine = common.machine_info()  # at the start: its load average is the load before
    planner = load_planner(args.model)
    config = PlanConfig()
    rows = []
    for n in args.robots:
        compile_s, _ = bench_cbs.warm_up_programs(planner, config, n, args.humans)
        trials = bench_cbs.run_trials(planner, config, n, args.humans, args.trials, args.seed, verbose=False)
        summary = bench_cbs.summarize(trials, config)
        row = {"robots": n, "first_call_s_including_compile": compile_s,
               **{k: summary[k] for k in ("wall_s_median", "wall_s_p95", "wall_s_max", "cpu_s_median",
                                          "expansions_median", "expansions_p95", "expansions_max", "solved_fraction",
                                          "hit_max_expansions_fraction")}}
        rows.append(row)
        print(json.dumps(row), flush=True)
    result = {
        "what": "plan_segment wall time and CBS expansions against the robot count (warm programs, compile apart)",
        "rows": rows,
        "machine": common.machine_with_load(machine),
        "config": {"plan": dataclasses.asdict(config), "model": planner.path, "humans": args.humans,
                   "trials_per_count": args.trials, "seed": args.seed, "map": "empty"},
    }
    out = common.write_json(args.out, result)
    plot(rows, Path(out).with_suffix(".png"), common.describe_machine(result["machine"]))
    print(f"wrote {out} and {Path(out).with_suffix('.png')}")
    return result


if __name__ == "__main__":
    main()
