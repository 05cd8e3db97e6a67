"""Sample statistics of a trained planner, as written into the bundled model card.

``sample_statistics(planner)`` draws unguided samples from start (0, 0) toward goal (8, 0) at
several urgencies and measures: NaN, progress after the
segment against the urgency's promise (H / u of the start-goal distance), step speeds, and
the share of samples with any step faster than 3 m/s.
"""

from __future__ import annotations

import jax
import numpy as np

from mrrd_jax.checkpoint import refresh_manifest
from mrrd_jax.config import DiffusionConfig, WorldConfig
from mrrd_jax.metrics import acceleration_norms

DEFAULT_URGENCIES = (50, 80, 120, 160)


def sample_statistics(planner, *, urgencies=DEFAULT_URGENCIES, n: int = 256, goal=(8.0, 0.0), seed: int = 0, dt: float = WorldConfig.dt) -> dict:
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


JOIN_URGENCIES = (50, 80, 120)  # waypoints to the goal; at 8 m: 1.6, 1.0 and 0.67 m/s
JOIN_TURN = 0.5  # rad, the heading of the pinned velocity off the goal direction in the "turned" rows


def join_statistics(planner, *, urgencies=JOIN_URGENCIES, n: int = 256, goal=(8.0, 0.0), seed: int = 0,
                    dt: float = WorldConfig.dt) -> dict:
    """How raw samples continue a pinned velocity: |acc| (m/s^2) at the join, per urgency.

    Start (0, 0), goal 8 m away; the velocity pinned at the urgency's promised speed d / (u dt),
    heading at the goal ("straight") or JOIN_TURN rad off it ("turned"). Raw unguided samples
    (no smoother). ``acc_join`` is centred at waypoint 1 (the pinned velocity's, so it holds the
    first free waypoint's jump), ``acc_next`` at waypoint 2, ``acc_later`` the mean from waypoint 6
    on (the samples' own jitter). A model that continues the velocity smoothly has
    ``acc_join`` near ``acc_later``. A model with ``ModelConfig.velocity_context`` is measured
    with the velocity in its context and without (``velocity_in_context``).
    """
    goal = np.asarray(goal, np.float32)
    dist = float(np.linalg.norm(goal))
    heading = float(np.arctan2(goal[1], goal[0]))
    rows = []
    key = jax.random.PRNGKey(seed)
    modes = (True, False) if planner.config.model.velocity_context else (False,)
    for u in urgencies:
        speed = dist / (u * dt)
        for name, turn in (("straight", 0.0), ("turned", JOIN_TURN)):
            for in_context in modes:
                key, sub = jax.random.split(key)
                velocity = speed * np.array([np.cos(heading + turn), np.sin(heading + turn)], np.float32)
                paths = planner.sample(sub, np.zeros(2, np.float32), goal, int(u), n, velocity=velocity,
                                       velocity_in_context=in_context)
                acc = acceleration_norms(paths, dt).mean(axis=0)
                rows.append({"urgency": int(u), "start": name, "velocity_in_context": in_context,
                             "speed_mps": round(speed, 3), "acc_join": float(acc[0]), "acc_next": float(acc[1]),
                             "acc_later": float(acc[5:].mean())})
    return {"goal": goal.tolist(), "samples": n, "turn_rad": JOIN_TURN, "rows": rows}


def refresh_card_statistics(export_dir) -> dict:
    """Recompute the sample and join statistics of an exported planner in place (weights untouched):
    ``model_card.json`` and ``MODEL_CARD.md`` rewritten, the manifest refreshed."""
    import json
    from pathlib import Path

    from mrrd_jax.planner import load_planner

    export_dir = Path(export_dir)
    card_file = export_dir / "model_card.json"
    card = json.loads(card_file.read_text())
    planner = load_planner(export_dir)
    card["sample_statistics"] = sample_statistics(planner)
    card["join_statistics"] = join_statistics(planner)
    card_file.write_text(json.dumps(card, indent=2))
    write_markdown_card(export_dir)
    return card


JOIN_TRAINING_FIELDS = ("p_velocity", "early_loss_weight", "early_loss_span")  # train/train_bundled.py flags


def _diffusion_setting(card: dict, name: str):
    """The card's ``DiffusionConfig`` field ``name`` (absent: the default, as in directories written
    before the field existed)."""
    return card["config"]["diffusion"].get(name, getattr(DiffusionConfig(), name))


def _join_training_lines(card: dict) -> list[str]:
    """The card's lines on how the model was taught the pinned velocity."""
    get = lambda name: _diffusion_setting(card, name)  # noqa: E731
    return [
        f"- the pinned velocity in the context: {'yes' if card['config']['model'].get('velocity_context') else 'no'} "
        "(model.velocity_context; otherwise only as the inpainted waypoint 1)",
        f"- windows with the velocity pinned: {get('p_velocity'):.0%}; extra loss weight on the first free "
        f"waypoints: {get('early_loss_weight')} (falling to 0 over {get('early_loss_span')} waypoints; with it "
        "the losses are weighted means)",
    ]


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
        *_join_training_lines(card),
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
    j = card.get("join_statistics")
    if j is not None:
        lines += [
            "## The join: raw samples continuing a pinned velocity",
            f"start [0, 0], goal {j['goal']}, {j['samples']} raw samples per row (no smoother), start and velocity "
            f"pinned, the velocity at the urgency's speed heading at the goal (straight) or {j['turn_rad']} rad off it "
            "(turned). Mean |acceleration| centred at the pinned waypoint 1 (the first free waypoint's jump), at "
            "waypoint 2, and from waypoint 6 on.",
            "",
            "| u | start | velocity in the context | speed (m/s) | at the join (m/s^2) | next (m/s^2) | later (m/s^2) |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in j["rows"]:
            ctx = "yes" if r.get("velocity_in_context") else "no"
            lines.append(f"| {r['urgency']} | {r['start']} | {ctx} | {r['speed_mps']:.2f} | {r['acc_join']:.2f} | "
                         f"{r['acc_next']:.2f} | {r['acc_later']:.2f} |")
        lines.append("")
    if (export_dir / "loss.png").exists():
        lines += ["![loss curve](loss.png)", ""]
    flags = "".join(f" --{name.replace('_', '-')} {_diffusion_setting(card, name)}" for name in JOIN_TRAINING_FIELDS
                    if _diffusion_setting(card, name) != getattr(DiffusionConfig(), name))
    flags += " --velocity-context" if card["config"]["model"].get("velocity_context") else ""
    lines += [f"Reproduce: `python train/train_bundled.py{flags}` (about 30 min on 2 CPU cores).", ""]
    (export_dir / "MODEL_CARD.md").write_text("\n".join(lines))
    refresh_manifest(export_dir)  # list MODEL_CARD.md in the export's sha256 manifest


# ----------------------------------------------------------------------------------------------
# Fixed-time (goal-pinned, urgency-free) models: the CoBL-style baseline's model
# ----------------------------------------------------------------------------------------------

DEFAULT_DISTANCES = (4.0, 8.0, 11.0)  # m, start-goal distances of the fixed-time sample statistics


def fixed_time_statistics(planner, *, distances=DEFAULT_DISTANCES, n: int = 256, seed: int = 0, dt: float = WorldConfig.dt) -> dict:
    """Unguided samples of a fixed-time model from (0, 0) to (d, 0) for each distance d (m).

    Per distance: NaN, the largest start / end pin errors (m; both ends are pinned in normalised
    units, so 0 up to the float32 rounding of start + scale * x, ~1e-6 m), the median step speed against the path's promise d / ((H - 1) dt), the
    share of samples with any step faster than 3 m/s, and the median ratio of path length to d.
    """
    from mrrd_jax.baselines.cobl import CoblConfig, sample_fixed_time
    from mrrd_jax.denoiser import end_pinned_matrix

    smoother = end_pinned_matrix(planner.horizon, CoblConfig().smoothing)  # what the planner applies
    start = np.zeros(2, np.float32)
    h = planner.horizon
    duration = (h - 1) * dt
    rows = []
    key = jax.random.PRNGKey(seed)
    for d in distances:
        goal = np.array([d, 0.0], np.float32)
        key, sub = jax.random.split(key)
        paths = sample_fixed_time(planner, sub, start, goal, n)
        steps = np.linalg.norm(np.diff(paths, axis=1), axis=-1)  # (n, H-1) m
        smooth_steps = np.linalg.norm(np.diff(np.einsum("ij,bjd->bid", smoother, paths), axis=1), axis=-1)
        fastest = steps.argmax(axis=1)
        finite = bool(np.all(np.isfinite(paths)))
        rows.append(
            {
                "distance_m": float(d),
                "any_nan": not finite,
                "start_pin_error_m": float(np.max(np.linalg.norm(paths[:, 0] - start, axis=-1))),
                "end_pin_error_m": float(np.max(np.linalg.norm(paths[:, -1] - goal, axis=-1))),
                "expected_speed_mps": float(d / duration),
                "median_step_speed_mps": float(np.median(steps / dt)),
                "frac_samples_step_over_3mps": float(np.mean((steps / dt > 3.0).any(axis=1))),
                "frac_fastest_step_next_to_a_pin": float(np.mean((fastest == 0) | (fastest >= h - 3))),
                "frac_samples_step_over_3mps_smoothed": float(np.mean((smooth_steps / dt > 3.0).any(axis=1))),
                "median_length_ratio": float(np.median(steps.sum(axis=1) / d)),
                "median_max_lateral_m": float(np.median(np.abs(paths[..., 1]).max(axis=1))),
            }
        )
    checks = {
        "no_nan": not any(r["any_nan"] for r in rows),
        "end_pins_exact": all(r["end_pin_error_m"] <= 1e-4 and r["start_pin_error_m"] <= 1e-4 for r in rows),
        "median_speed_within_25pct_of_d_over_T": all(
            abs(r["median_step_speed_mps"] / r["expected_speed_mps"] - 1.0) <= 0.25 for r in rows),
        "fast_steps_under_1pct": all(r["frac_samples_step_over_3mps"] <= 0.01 for r in rows),
        "fast_steps_under_1pct_after_smoothing": all(r["frac_samples_step_over_3mps_smoothed"] <= 0.01 for r in rows),
    }
    return {"kind": "fixed_time", "smoothing_lambda": float(CoblConfig().smoothing), "start": start.tolist(), "horizon": h, "duration_s": duration,
            "samples_per_distance": n, "rows": rows, "checks": checks}


def write_fixed_time_markdown_card(export_dir) -> None:
    """Render ``model_card.json`` of an exported fixed-time model as ``MODEL_CARD.md`` beside it."""
    import json
    from pathlib import Path

    export_dir = Path(export_dir)
    card = json.loads((export_dir / "model_card.json").read_text())
    d, t, s, cfg = card["data"], card["training"], card["sample_statistics"], card["config"]
    choice = card.get("training_choice", {})
    measured = choice.get("measured")
    lines = [
        "# Fixed-time (CoBL-style baseline) model card",
        "",
        f"Temporal U-net, {card['parameters']:,} parameters, DDPM with {cfg['diffusion']['steps']} steps "
        f"({cfg['diffusion']['schedule']} schedule), epsilon prediction, EMA weights. One whole path of "
        f"{cfg['model']['horizon']} waypoints ({s['duration_s']:.1f} s after the start at 0.1 s) with BOTH ends pinned: "
        "waypoint 0 = start, last waypoint = goal (`DiffusionConfig.pin_goal`); no urgency (a one-entry table, "
        f"u = {cfg['model']['u_min']}); position scale {cfg['model']['position_scale']} m. Used by `--planner cobl` "
        "(`mrrd_jax.baselines.cobl`); the MRRD planner uses the bundled rolling-horizon model instead.",
        "",
        "## Data",
        f"- source: {d['source']}, scenes {', '.join(d['scenes']) or '-'}, resampled to {d['dt_s']} s "
        "(the scenes of the bundled model; the evaluation crowds zara1 / zara2 / univ are never seen)",
        f"- {d['train_tracks']} training tracks ({d['train_window_starts']} window starts of >= 81 waypoints), "
        f"{d['val_tracks']} validation tracks (validation = last 20 % of each scene's time span)",
        f"- track length (s): {d['track_length_s']}",
        "- every window: 80 waypoints from a uniformly drawn start, goal = the window's last waypoint exactly, "
        "random rotation",
        "",
        "## Training",
        f"- {t['steps']} steps, batch {t['batch_size']}, {t['steps_per_s'] and round(t['steps_per_s'], 1)} steps/s "
        f"over the run (compile {t['compile_s'] and round(t['compile_s'], 1)} s), {t['wall_s'] / 60:.1f} min wall "
        f"on {card['machine']['processor'] or card['machine']['platform']}",
    ]
    if measured:
        lines.append(
            f"- choice of steps x batch: {choice.get('rule', '')}; measured before training: "
            f"{measured['steps_per_s']:.1f} steps/s at batch {measured['batch_size']} "
            f"({measured['windows_per_s']:.0f} windows/s, load average {measured['load_average'][0]:.1f})")
    lines += [
        f"- final train loss {t['final_train_loss']:.4f}, final validation loss {t['final_val_loss']:.4f} "
        f"(predicting zero noise: {t['zero_noise_baseline_loss']})",
        "",
        "## Unguided samples",
        f"start {s['start']}, goal (d, 0), {s['samples_per_distance']} samples per distance, both ends pinned.",
        "",
        "| d (m) | d / T (m/s) | median step speed (m/s) | samples with a step > 3 m/s: raw | samples whose fastest step is "
        "next to a pin | after the planner's smoother | median length / d | median max lateral (m) | "
        "end-pin error (m) | NaN |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in s["rows"]:
        lines.append(
            f"| {r['distance_m']:.0f} | {r['expected_speed_mps']:.2f} | {r['median_step_speed_mps']:.2f} | "
            f"{r['frac_samples_step_over_3mps']:.3f} | {r['frac_fastest_step_next_to_a_pin']:.2f} | "
            f"{r['frac_samples_step_over_3mps_smoothed']:.3f} | {r['median_length_ratio']:.2f} | "
            f"{r['median_max_lateral_m']:.2f} | {r['end_pin_error_m']:.1e} | {'yes' if r['any_nan'] else 'no'} |"
        )
    lines += [
        "",
        "Raw samples jump at the pinned ends (the free waypoints next to a pin do not quite meet it; "
        "\"next to a pin\" = the fastest step of a sample is its first or one of its last two), and the jump is "
        "largest for long, fast paths (11 m in 7.9 s is faster than most training walkers). The planner "
        f"smooths every candidate with both ends kept (lambda {s.get('smoothing_lambda', 10.0):g}) before "
        "checking and executing it; the smoothed column is what it executes (unguided).",
    ]
    lines += ["", "Checks: " + ", ".join(f"{k}: {'pass' if v else 'FAIL'}" for k, v in s["checks"].items()), ""]
    if (export_dir / "loss.png").exists():
        lines += ["![loss curve](loss.png)", ""]
    lines += [f"Reproduce: `python train/train_cobl.py --steps {t['steps']} --batch {t['batch_size']}` "
              "(`--bench 30` first measures steps/s).", ""]
    (export_dir / "MODEL_CARD.md").write_text("\n".join(lines))
    refresh_manifest(export_dir)  # list MODEL_CARD.md in the export's sha256 manifest
