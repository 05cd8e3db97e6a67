"""Sample statistics of a trained planner, as written into the bundled model card.

``sample_statistics(planner)`` draws unguided samples from start (0, 0) toward goal (8, 0) at
several urgencies and measures what the foundation issue asks for: NaN, progress after the
segment against the urgency's promise (H / u of the start-goal distance), step speeds, and
the share of samples with any step faster than 3 m/s.
"""

from __future__ import annotations

import jax
import numpy as np

DEFAULT_URGENCIES = (50, 80, 120, 160)


def sample_statistics(planner, *, urgencies=DEFAULT_URGENCIES, n: int = 256, goal=(8.0, 0.0), seed: int = 0, dt: float = 0.1) -> dict:
    start = np.zeros(2, np.float32)
    goal = np.asarray(goal, np.float32)
    dist = float(np.linalg.norm(goal - start))
    h = planner.horizon
    rows = []
    key = jax.random.PRNGKey(seed)
    for u in urgencies:
        key, sub = jax.random.split(key)
        paths = planner.sample(sub, start, goal, int(u), n)
        steps = np.linalg.norm(np.diff(paths, axis=1), axis=-1) / dt  # (n, H-1) m/s
        progress = dist - np.linalg.norm(paths[:, -1] - goal[None], axis=-1)
        expected = h / u * dist
        rows.append(
            {
                "urgency": int(u),
                "any_nan": bool(np.isnan(paths).any()),
                "mean_progress_m": float(progress.mean()),
                "expected_progress_m": float(expected),
                "progress_ratio": float(progress.mean() / expected),
                "median_step_speed_mps": float(np.median(steps)),
                "frac_samples_step_over_3mps": float(np.mean((steps > 3.0).any(axis=1))),
            }
        )
    speeds = [r["median_step_speed_mps"] for r in rows]
    checks = {
        "no_nan": not any(r["any_nan"] for r in rows),
        "progress_within_25pct": all(abs(r["progress_ratio"] - 1.0) <= 0.25 for r in rows),
        "median_speed_in_0.3_2.0": all(0.3 <= s <= 2.0 for s in speeds),
        "median_speed_decreasing_with_u": all(a > b for a, b in zip(speeds, speeds[1:])),
        "fast_steps_under_1pct": all(r["frac_samples_step_over_3mps"] <= 0.01 for r in rows),
    }
    return {"start": start.tolist(), "goal": goal.tolist(), "samples_per_urgency": n, "rows": rows, "checks": checks}


def write_markdown_card(export_dir) -> None:
    """Render ``model_card.json`` of an exported planner as ``MODEL_CARD.md`` beside it."""
    import json
    from pathlib import Path

    export_dir = Path(export_dir)
    card = json.loads((export_dir / "model_card.json").read_text())
    d, t, s = card["data"], card["training"], card["sample_statistics"]
    lines = [
        "# Bundled model card",
        "",
        f"Temporal U-net, {card['parameters']:,} parameters, DDPM with {card['config']['diffusion']['steps']} steps "
        f"({card['config']['diffusion']['schedule']} schedule), epsilon prediction, EMA weights.",
        "",
        "## Data",
        f"- source: {d['source']}, scenes {', '.join(d['scenes']) or '-'}, resampled to {d['dt_s']} s",
        f"- {d['train_tracks']} training tracks ({d['train_window_starts']} window starts), {d['val_tracks']} validation tracks "
        "(validation = last 20 % of each scene's time span)",
        f"- track length (s): {d['track_length_s']}",
        f"- window starts reaching urgency u: {d['starts_reaching_u']} (urgency-balanced sampling)",
        "",
        "## Training",
        f"- {t['steps']} steps, batch {t['batch_size']}, {t['steps_per_s'] and round(t['steps_per_s'], 1)} steps/s "
        f"(compile {t['compile_s'] and round(t['compile_s'], 1)} s) on {card['machine']['processor'] or card['machine']['platform']}",
        f"- final train loss {t['final_train_loss']:.4f}, final validation loss {t['final_val_loss']:.4f} "
        f"(predicting zero noise: {t['zero_noise_baseline_loss']})",
        "",
        "## Unguided samples",
        f"start {s['start']}, goal {s['goal']}, {s['samples_per_urgency']} samples per urgency, only the start pinned.",
        "",
        "| u | progress (m) | expected H/u*d (m) | ratio | median speed (m/s) | samples with a step > 3 m/s |",
        "|---|---|---|---|---|---|",
    ]
    for r in s["rows"]:
        lines.append(
            f"| {r['urgency']} | {r['mean_progress_m']:.2f} | {r['expected_progress_m']:.2f} | {r['progress_ratio']:.2f} | "
            f"{r['median_step_speed_mps']:.2f} | {r['frac_samples_step_over_3mps']:.3f} |"
        )
    lines += ["", "Checks: " + ", ".join(f"{k}: {'pass' if v else 'FAIL'}" for k, v in s["checks"].items()), ""]
    if (export_dir / "loss.png").exists():
        lines += ["![loss curve](loss.png)", ""]
    lines += ["Reproduce: `python train/train_bundled.py` (about 30 min on 2 CPU cores).", ""]
    (export_dir / "MODEL_CARD.md").write_text("\n".join(lines))
