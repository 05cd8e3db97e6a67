"""eval/soak.py without running a rollout: the chunk plan, the metric checks, the log's resume rules, the summary."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import pytest

from mrrd_jax.config import WorldConfig

SCRIPTS = Path(__file__).resolve().parents[1] / "eval"


@pytest.fixture()
def soak(monkeypatch):
    monkeypatch.syspath_prepend(str(SCRIPTS))
    import soak

    return soak


def _args(**kw):
    base = {"trials": 37, "chunk": 5, "robots": (1, 15), "robot_slots": "bucket", "maps": ["empty", "simple"],
            "crowds": ["social_force"], "predictors": ["perfect", "constant_velocity"], "seed": 3}
    return SimpleNamespace(**{**base, **kw})


def test_chunk_plan_covers_every_trial_once_round_robin(soak):
    args = _args()
    settings = soak.make_settings(args)
    plan = soak.chunk_plan(args, settings)
    assert plan == soak.chunk_plan(args, settings)  # deterministic in the options
    assert sum(ch["trials"] for ch in plan) == 37
    per = [sum(ch["trials"] for ch in plan if ch["setting_index"] == i) for i in range(len(settings))]
    assert per == [10, 9, 9, 9]  # as even as it goes, the first settings one more
    assert len({ch["id"] for ch in plan}) == len(plan)
    assert [ch["setting_index"] for ch in plan[:4]] == [0, 1, 2, 3]  # round-robin
    assert all(1 <= ch["robots"] <= 15 and ch["robot_slots"] in (4, 8, 16) and ch["robots"] <= ch["robot_slots"]
               for ch in plan)
    assert {ch["robot_slots"] for ch in soak.chunk_plan(_args(robot_slots="max"), settings)} == {16}


def test_metric_faults(soak):
    good = {"rr": False, "gr": 0.1, "tp": math.nan, "frac_over_budget": math.nan, "arrival_rate": 1.0,
            "arrival_speed": 0.2, "num_robots": 1, "walkers": 12, "min_robot_distance": math.inf,
            "min_obstacle_sdf": math.inf, "min_human_distance": 0.8, "planning_times": None, "halted": False}
    assert soak.metric_faults(good, obstacles=False) == []
    assert soak.metric_faults(good, obstacles=True) == ["min_obstacle_sdf"]
    assert soak.metric_faults({**good, "gr": math.nan}, obstacles=False) == ["gr"]
    assert soak.metric_faults({**good, "arrival_speed": math.nan}, obstacles=False) == ["arrival_speed"]
    assert soak.metric_faults({**good, "arrival_speed": math.nan, "arrival_rate": 0.0}, obstacles=False) == []
    assert soak.metric_faults({**good, "num_robots": 3}, obstacles=False) == ["min_robot_distance"]
    assert soak.metric_faults({**good, "min_human_distance": math.inf}, obstacles=False) == ["min_human_distance"]


def test_log_resume_rules(soak, tmp_path):
    log = tmp_path / "soak.jsonl"
    identity = {"trials": 10, "plan": {"perfect": {"sampler": {"samples": 4}}}}
    assert soak.open_log(log, identity) == ([], 0)
    with log.open("ab") as fh:
        soak._append(fh, {"kind": "run", "run": 0})
        soak._append(fh, {"kind": "chunk", "id": "0.0"})
    whole = log.stat().st_size
    with log.open("ab") as fh:
        fh.write(b'{"kind": "chunk", "id": "1.')  # a kill while writing
    with pytest.warns(UserWarning, match="torn last line"):
        records, runs = soak.open_log(log, identity)
    assert [r["kind"] for r in records] == ["header", "run", "chunk"] and runs == 1
    assert log.stat().st_size == whole  # cut back to the last complete record
    with pytest.raises(soak.SoakError, match=r"plan\.perfect\.sampler\.samples"):
        soak.open_log(log, {"trials": 10, "plan": {"perfect": {"sampler": {"samples": 8}}}})
    log.write_bytes(log.read_bytes().replace(b'"run": 0', b'"run": 0,,'))  # damaged, not the last line
    with pytest.raises(soak.SoakError, match="line 2 is damaged"):
        soak.open_log(log, identity)


def test_summary_counts_failures_and_completion(soak):
    args = _args(trials=4, chunk=2, maps=["empty"], predictors=["perfect"])
    settings = soak.make_settings(args)
    plan = soak.chunk_plan(args, settings)
    metrics = {"rr": False, "rh": True, "ro": False, "gr": 0.1, "tt": 5.0, "acc": 0.5, "arrival": True, "halted": False}
    trial = {"finite": True, "teleport": False, "metric_faults": [], "failed": False, "max_step_speed": 1.0,
             "safety_adjusted_steps": 3, "metrics": metrics}
    ok = {**plan[0], "kind": "chunk", "run": 0, "elapsed_s": 1.0, "error": None, "compiled": True, "rollout_wall_s": 9.0,
          "trial_records": [trial, {**trial, "metric_faults": ["gr"], "failed": True, "safety_adjusted_steps": 0}],
          "status_counts": {"ok": 4}, "expansions": [0, 1], "unsolved_horizons": 0, "planned_horizons": 2,
          "fast_steps": []}
    context = {"config": {}, "machine": {}, "runs": [{"run": 0, "wall_s": 2.0, "command": "c", "git": {}}], "log": "l"}
    report = soak.build_summary([ok], plan, settings, context, WorldConfig())
    assert not report["complete"] and report["chunks_done"] == 1 and report["compiles"] == 1
    assert report["totals"]["trials"] == 2 and report["totals"]["metric_nan_trials"] == 1
    assert report["totals"]["safety_adjusted_steps"] == 3 and report["totals"]["trials_with_safety_adjustment"] == 1
    failed = {**plan[1], "kind": "chunk", "run": 1, "elapsed_s": 1.0, "compiled": None, "rollout_wall_s": None,
              "error": {"error": "ValueError: x", "traceback": "..."}}
    report = soak.build_summary([ok, failed], plan, settings, context, WorldConfig())
    assert report["complete"] and report["totals"]["exceptions"] == 2 and report["totals"]["failed_trials"] == 3
    assert not report["ok"] and report["errors"][0]["error"] == "ValueError: x"
    json.dumps(soak.clean(report), allow_nan=False)
