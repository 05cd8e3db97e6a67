"""Comparison tables in the layout of the paper's Tables I-IV: every planner, ours beside the paper's.

    python eval/compare_planners.py [--predictor perfect] [--tables-dir eval/results/tables]

Reads ``<tables-dir>/<planner>/<predictor>/<cell>/summary.json`` written by
``eval/run_tables.py --planner P`` (planners mrrd, mrrd_sequential, cobl, orca) and writes
``<tables-dir>/COMPARISON_<predictor>.md``. Missing cells print as "-". The paper's rows
(CoBL-Diffusion, Navi-STAR, Ours (No Parallelization), Ours) are typed in from its Tables I-IV;
Navi-STAR is not reimplemented here (its published numbers only).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import common

ROBOTS = (6, 9, 12, 15)
MAPS = ("empty", "simple", "spheres_sparse", "spheres")

# paper Table I: per robot count (R-R, R-H, SR, GR); Table II: (T_P, T_T, Acc)
PAPER_T1 = {
    "CoBL-Diffusion (paper)": [(.10, .22, .68, 1.00), (.10, .34, .56, 1.80), (.24, .38, .44, 1.28), (.28, .54, .32, 1.46)],
    "Navi-STAR (paper)": [(.38, .76, .16, .90), (.58, .85, .04, 1.00), (.90, 1.00, .00, .92), (.98, .96, .00, 1.12)],
    "Ours, no parallelization (paper)": [(.00, .04, .96, .36), (.00, .04, .96, .36), (.00, .12, .88, .40), (.00, .14, .86, .44)],
    "MRRD (paper)": [(.00, .00, 1.00, .29), (.00, .04, .96, .24), (.00, .08, .92, .34), (.00, .08, .92, .37)],
}
PAPER_T2 = {
    "CoBL-Diffusion (paper)": [(25.2, 8.0, .242), (71.7, 8.0, .402), (49.2, 8.0, .316), (60.2, 8.0, .319)],
    "Navi-STAR (paper)": [(7.1, 19.1, .193), (10.1, 20.0, .123), (13.4, 20.0, .207), (17.3, 20.0, .179)],
    "Ours, no parallelization (paper)": [(14.5, 17.0, .043), (34.6, 16.8, .047), (33.3, 17.6, .046), (38.6, 17.6, .047)],
    "MRRD (paper)": [(2.9, 16.3, .046), (3.3, 16.0, .051), (4.3, 17.4, .046), (8.8, 17.6, .046)],
}
# paper Table III: per map (R-R, R-H, R-O, SR, GR); Table IV: (T_P, T_T, Acc)
PAPER_T3 = {
    "CoBL-Diffusion (paper)": [(.04, .70, .00, .30, 1.20), (.16, .42, .20, .42, 1.09), (.10, .64, .48, .18, 1.56), (.26, .60, .94, .00, 2.08)],
    "MRRD (paper)": [(.00, .04, .00, .96, .50), (.00, .10, .18, .72, .42), (.00, .02, .12, .88, .54), (.00, .10, .30, .56, .52)],
}
PAPER_T4 = {
    "CoBL-Diffusion (paper)": [(52.3, 8.0, .313), (49.6, 8.0, .325), (55.3, 8.0, .348), (54.1, 8.0, .363)],
    "MRRD (paper)": [(3.7, 17.6, .049), (3.5, 17.6, .051), (4.3, 17.6, .054), (5.1, 17.4, .065)],
}
OURS = {"cobl": "CoBL-style (ours)", "orca": "ORCA (ours, pyrvo)", "mrrd_sequential": "MRRD, no parallelization (ours)",
        "mrrd": "MRRD (ours)"}


def _load(tables: Path, planner: str, predictor: str, cell: str):
    f = tables / planner / predictor / cell / "summary.json"
    return json.loads(f.read_text()) if f.exists() else None


def _f(x, nd=2):
    return "-" if x is None else f"{x:.{nd}f}"


def _row(label, cells):
    return "| " + label + " | " + " | ".join(cells) + " |"


SAFETY_T1, SAFETY_T3 = ("rr", "rh", "sr", "gr"), ("rr", "rh", "ro", "sr", "gr")


def _safety(s, keys):
    return " / ".join(_f(s[k]) for k in keys)


def _ftime(x):
    """Planning time: 1 decimal, or 3 below 0.1 s (ORCA) so it does not print as 0.0."""
    return "-" if x is None else (f"{x:.3f}" if x < 0.1 else f"{x:.1f}")


def _efficiency(s):
    return f"{_ftime(s['tp'])} / {_f(s['tt'], 1)} / {_f(s['acc'], 3)}"


def _section(title, columns, header, paper, paper_cell, tables, predictor, cell_name, ours_cell):
    """One table: the paper's rows, then one row per planner of ours (cells from summary.json)."""
    lines = ["", f"## {title}", "", "| planner | " + " | ".join(f"{c}: {header}" for c in columns) + " |",
             "|---|" + "---|" * len(columns)]
    for label, vals in paper.items():
        lines.append(_row(label, [paper_cell(v) for v in vals]))
    for p, label in OURS.items():
        cells = []
        for c in columns:
            s = _load(tables, p, predictor, cell_name(c))
            cells.append("-" if s is None else ours_cell(s))
        lines.append(_row(label, cells))
    return lines


def _sampler_lines(tables: Path, predictor: str) -> list[str]:
    """Which sampler settings each diffusion planner's cells ran with (read from their summary.json)."""
    lines = []
    for planner in ("mrrd", "mrrd_sequential"):
        folder = tables / planner / predictor
        seen = set()
        for summary in sorted(folder.glob("*/summary.json")) if folder.exists() else []:
            sampler = json.loads(summary.read_text()).get("config", {}).get("sampler", {})
            clip = sampler.get("x0_clip")
            seen.add(f"B = {sampler.get('samples')}, S = {sampler.get('steps')} {sampler.get('solver', 'ddpm')} steps, "
                     f"x0 clip {'none' if not clip else clip}")
        if seen:
            lines.append(f"- {planner} cells: " + "; ".join(sorted(seen)))
    return (["", "Sampler settings of the diffusion planners' cells (from their summary.json):", *lines]
            if lines else [])


def build(tables: Path, predictor: str) -> str:
    out = [f"# Planner comparison, Tables I-IV layout ({predictor} prediction)", "",
           "Rows marked (paper) are the published numbers of the MRRD paper (its machine: Threadripper 3990X + "
           "RTX 3090 Ti); rows marked (ours) are computed here by `eval/run_tables.py --planner P` on the machine "
           "named in each cell's summary.json. Paper Acc and ours are not on the same finite difference (see "
           "RESULTS.md). Empty cells: not run."]
    out += _sampler_lines(tables, predictor)
    safety = lambda v: " / ".join(_f(x) for x in v)  # noqa: E731
    timing = lambda v: f"{v[0]:.1f} / {v[1]:.1f} / {v[2]:.3f}"  # noqa: E731
    t1 = lambda n: f"t1_empty_{n}"  # noqa: E731
    t3 = lambda m: f"t3_{m}_10"  # noqa: E731
    out += _section("Table I: empty map, collisions and goal reaching", ROBOTS, "R-R / R-H / SR / GR", PAPER_T1,
                    safety, tables, predictor, t1, lambda s: _safety(s, SAFETY_T1))
    out += _section("Table II: empty map, time and acceleration", ROBOTS, "T_P (s) / T_T (s) / Acc", PAPER_T2,
                    timing, tables, predictor, t1, _efficiency)
    out += _section("Table III: 10 robots, obstacle maps, collisions and goal reaching", MAPS,
                    "R-R / R-H / R-O / SR / GR", PAPER_T3, safety, tables, predictor, t3, lambda s: _safety(s, SAFETY_T3))
    out += _section("Table IV: 10 robots, obstacle maps, time and acceleration", MAPS, "T_P (s) / T_T (s) / Acc",
                    PAPER_T4, timing, tables, predictor, t3, _efficiency)
    out += ["", "Navi-STAR (an RL planner) is not reimplemented: its rows are the paper's published numbers.", ""]
    notes = tables / "BASELINE_NOTES.md"
    if notes.exists():
        out += [notes.read_text()]
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--predictor", default="perfect", choices=("perfect", "constant_velocity"))
    ap.add_argument("--tables-dir", default=str(common.RESULTS / "tables"))
    args = ap.parse_args()
    tables = Path(args.tables_dir)
    text = build(tables, args.predictor)
    dest = tables / f"COMPARISON_{args.predictor}.md"
    dest.write_text(text)
    print(f"wrote {dest}")


if __name__ == "__main__":
    main()
