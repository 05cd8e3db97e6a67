"""Tests for mrrd_jax.metrics on hand-built executed trajectories with known answers."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mrrd_jax.config import WorldConfig
from mrrd_jax.metrics import (
    TrialArrays,
    acceleration_norms,
    batch_rollout_metrics,
    halted_from_status,
    markdown_table,
    planning_metrics,
    rollout_metrics,
    summarize,
    trial_metrics,
    trial_metrics_arrays,
)
from mrrd_jax.segment import STATUS_HOLDING, STATUS_INACTIVE, STATUS_NO_FEASIBLE, STATUS_OK
from mrrd_jax.validation import InputError
from mrrd_jax.world.maps import get_map

T = 21  # positions per robot (20 steps of 0.1 s) in most tests
DT = 0.1
EMPTY = get_map("empty")


def _hold(point, t_len=T):
    """(t_len, 2) robot / human standing still at point."""
    return np.broadcast_to(np.asarray(point, np.float32), (t_len, 2)).copy()


def _line(start, velocity, t_len=T):
    """(t_len, 2) constant-velocity track (m, m/s)."""
    t = np.arange(t_len)[:, None] * DT
    return (np.asarray(start, np.float64) + t * np.asarray(velocity, np.float64)).astype(np.float32)


def _quiet_trial():
    """3 robot slots (last masked) standing far apart with far goals; 2 humans far away."""
    positions = np.stack([_hold((-5.0, -5.0)), _hold((5.0, -5.0)), _hold((0.0, 0.0))])
    goals = np.array([[-5.0, 5.0], [5.0, 5.0], [0.0, 0.0]], np.float32)
    robot_mask = np.array([True, True, False])
    humans = np.stack([_hold((-8.0, 8.0)), _hold((8.0, 8.0))])
    present = np.ones((2, T), bool)
    return dict(positions=positions, goals=goals, robot_mask=robot_mask, human_positions=humans,
                human_present=present)


def _metrics(trial, world_map=EMPTY, **kw):
    return trial_metrics(trial["positions"], trial["goals"], trial["robot_mask"], trial["human_positions"],
                         trial["human_present"], world_map, **kw)


# ------------------------------------------------------------------ collisions


def test_quiet_trial_has_no_collision_and_sane_values():
    m = _metrics(_quiet_trial())
    assert not (m["rr"] or m["rh"] or m["ro"] or m["collision"])
    assert m["gr"] == pytest.approx(10.0)
    assert m["acc"] == pytest.approx(0.0) and m["path_length"] == pytest.approx(0.0)
    assert m["min_robot_distance"] == pytest.approx(10.0)
    assert m["min_human_distance"] == pytest.approx(math.hypot(3.0, 13.0), rel=1e-5)
    assert m["min_obstacle_sdf"] == math.inf  # empty map
    assert m["num_robots"] == 2 and m["halted"] is None


def test_planted_robot_robot_collision_at_a_waypoint():
    trial = _quiet_trial()
    # robot 1 comes to 0.2 m from robot 0 at step 10 and back again
    track = _hold((5.0, -5.0))
    track[10] = (-4.8, -5.0)
    trial["positions"][1] = track
    m = _metrics(trial)
    assert m["rr"] and not m["rh"] and not m["ro"]
    assert m["min_robot_distance"] == pytest.approx(0.2, abs=1e-5)


def test_robot_robot_swap_only_visible_at_sub_steps():
    trial = _quiet_trial()
    a = _hold((-5.0, -5.0))
    b = _hold((-4.0, -5.0))
    a[11:], b[11:] = (-4.0, -5.0), (-5.0, -5.0)  # swap between steps 10 and 11 (1 m apart at every waypoint)
    trial["positions"][0], trial["positions"][1] = a, b
    assert _metrics(trial)["rr"]  # at sub-step fraction 0.4: 0.2 m apart
    assert not _metrics(trial, world=WorldConfig(substeps=1))["rr"]  # waypoints alone miss it


def test_planted_robot_human_collision_and_absent_humans_ignored():
    trial = _quiet_trial()
    trial["human_positions"][0] = _hold((-5.0, -4.6))  # 0.4 m < 0.45 from robot 0
    m = _metrics(trial)
    assert m["rh"] and not m["rr"]
    assert m["min_human_distance"] == pytest.approx(0.4, abs=1e-5)
    trial["human_present"][0] = False  # the same human, never present
    m = _metrics(trial)
    assert not m["rh"] and m["min_human_distance"] > 1.0


def test_full_timeline_counts_a_parked_robot_walked_into_after_the_last_arrival():
    """Every robot is at its goal from step 0 (the paper's window ends there); a human walks into
    robot 0 at step 15: not an R-H in the window, an R-H over the full timeline."""
    trial = _quiet_trial()
    trial["goals"] = np.array([[-5.0, -5.0], [5.0, -5.0], [0.0, 0.0]], np.float32)
    trial["human_positions"][0] = _line((-5.0, -6.5), (0.0, 1.0))  # at (-5, -5) at step 15
    m = _metrics(trial)
    assert not m["rh"] and m["rh_full"] and not m["collision"] and m["collision_full"]
    assert m["min_human_distance_full"] == pytest.approx(0.0, abs=1e-5)
    s = summarize([m, _metrics(_quiet_trial())])
    assert s["rh"] == 0.0 and s["rh_full"] == 0.5 and s["sr_full"] == 0.5 and s["sr"] == 1.0


def test_rh_seen_leaves_out_a_walker_who_appears_on_the_robot():
    """A human present from step 12 only, already 0.3 m from robot 0: an R-H, but not a "seen" one;
    the same human present all along (walking in): seen."""
    trial = _quiet_trial()
    trial["human_positions"][0] = _hold((-5.0, -4.7))
    trial["human_present"][0] = np.arange(T) >= 12
    m = _metrics(trial)
    assert m["rh"] and not m["rh_seen"]
    trial["human_positions"][0] = _line((-5.0, -6.5), (0.0, 1.0))  # reaches the robot at step ~10
    trial["human_present"][0] = True
    m = _metrics(trial)
    assert m["rh"] and m["rh_seen"]
    assert m["walkers"] == 2


def test_human_present_at_a_single_step_counts():
    trial = _quiet_trial()
    trial["human_positions"][0] = _hold((-5.0, -4.6))
    trial["human_present"][0] = False
    trial["human_present"][0, 10] = True  # present at step 10 only: collides at that waypoint
    assert _metrics(trial)["rh"]
    trial["human_present"][0, 10] = False
    trial["human_positions"][0, 11] = (-5.0, -5.0)  # on the robot, but only while absent
    assert not _metrics(trial)["rh"]


def test_masked_robots_are_ignored():
    trial = _quiet_trial()
    # the masked slot sits on robot 0 for 10 steps, then on human 1: nothing may count
    slot = _hold((-5.0, -5.0))
    slot[10:] = (8.0, 8.3)
    trial["positions"][2] = slot
    m = _metrics(trial)
    assert not m["rr"] and not m["rh"]
    assert m["gr"] == pytest.approx(10.0) and m["num_robots"] == 2
    assert m["min_robot_distance"] == pytest.approx(10.0)
    trial["robot_mask"][2] = True
    m = _metrics(trial)
    assert m["rr"] and m["rh"] and m["num_robots"] == 3


def test_robot_obstacle_collision_on_spheres_map():
    spheres = get_map("spheres")  # circle (-3, 0) r 0.75
    trial = _quiet_trial()
    trial["positions"][0] = _line((-6.0, 0.8), (3.0, 0.0))  # passes over the circle top: SDF 0.05
    assert _metrics(trial, spheres)["ro"]
    trial["positions"][0] = _line((-6.0, 1.0), (3.0, 0.0))  # SDF 0.25 >= 0.15
    m = _metrics(trial, spheres)
    assert not m["ro"] and m["min_obstacle_sdf"] == pytest.approx(0.25, abs=1e-4)
    assert not _metrics(trial, EMPTY)["ro"]


# ------------------------------------------------------------------ goal, time, kinematics


def test_constant_acceleration_gives_acc_a_and_zero_jerk():
    a = 0.5  # m/s^2 along x, never arrives (goal far away)
    t = np.arange(T) * DT
    track = np.stack([0.5 * a * t**2 - 5.0, np.full(T, -5.0)], axis=1).astype(np.float32)
    trial = _quiet_trial()
    trial["positions"][0] = track
    trial["positions"][1] = np.array([[5.0, -5.0]]) + (track - track[0])  # the same motion
    m = _metrics(trial)
    assert m["acc"] == pytest.approx(a, rel=1e-3)
    assert m["jerk"] == pytest.approx(0.0, abs=0.05)
    assert m["path_length"] == pytest.approx(0.5 * a * t[-1] ** 2, rel=1e-4)
    assert m["max_speed"] == pytest.approx(a * (t[-1] - DT / 2), rel=1e-3)  # last step's mean speed
    assert not m["arrival"] and m["tt"] == pytest.approx((T - 1) * DT)


def test_host_acceleration_norms_match_the_compiled_acc():
    # the NumPy helper of the diagnostics gives the samples behind Acc: a constant acceleration
    # reads a at every step, a straight constant velocity 0, and on a trial that never arrives
    # their mean is the compiled metric's acc (any leading axes, time on the second-last)
    a, t = 0.5, np.arange(T) * DT
    track = np.stack([0.5 * a * t**2 - 5.0, np.full(T, -5.0)], axis=1).astype(np.float32)
    straight = np.stack([0.8 * t, 0.3 * t], axis=1)
    norms = acceleration_norms(np.stack([track, straight])[None], DT)
    assert norms.shape == (1, 2, T - 2)
    np.testing.assert_allclose(norms[0, 0], a, rtol=1e-3)
    np.testing.assert_allclose(norms[0, 1], 0.0, atol=1e-9)
    trial = _quiet_trial()
    trial["positions"][0] = track
    trial["positions"][1] = np.array([[5.0, -5.0]]) + (track - track[0])
    assert _metrics(trial)["acc"] == pytest.approx(float(acceleration_norms(track, DT).mean()), rel=1e-5)


def test_paper_convention_acc_and_p99_acceleration():
    # robot 0 drives at constant speed except one 1 m/s velocity jump at step 20; robot 1 is the
    # constant acceleration of the test above: acc_step = acc * dt (the paper's per-step |dv|),
    # and the p99 of the pooled |a_t| samples sees robot 0's spike, which the mean dilutes
    a, t = 0.5, np.arange(T) * DT
    trial = _quiet_trial()
    speed = np.where(np.arange(T - 1) < 20, 0.5, 1.5)  # m/s per step
    x = np.concatenate([[0.0], np.cumsum(speed * DT)]) - 5.0
    trial["positions"][0] = np.stack([x, np.full(T, -5.0)], axis=1)
    trial["positions"][1] = np.stack([0.5 * a * t**2 + 2.0, np.full(T, 5.0)], axis=1)
    m = _metrics(trial)
    assert m["acc_step"] == pytest.approx(m["acc"] * DT, rel=1e-6)
    spike = 1.0 / DT  # m/s^2: a 1 m/s jump within one step
    samples = np.concatenate([np.where(np.arange(1, T - 1) == 20, spike, 0.0), np.full(T - 2, a)])
    assert m["acc_p99"] == pytest.approx(np.percentile(samples, 99), rel=1e-3)
    assert m["acc_p99"] > m["acc"]
    s = summarize([m, m])
    assert s["acc_step"] == pytest.approx(m["acc_step"]) and s["acc_p99"] == pytest.approx(m["acc_p99"])
    header = markdown_table(s).splitlines()[0]
    assert "Acc/step (m/s)" in header and "Acc p99 (m/s^2)" in header and "v max (m/s)" in header


def test_final_distance_gives_gr():
    trial = _quiet_trial()
    trial["positions"][0] = _hold((0.0, 0.0))
    trial["goals"][0] = (3.0, 4.0)  # 5 m away
    trial["positions"][1] = _hold((5.0, 5.0))
    trial["goals"][1] = (5.0, 5.0)  # at goal
    m = _metrics(trial)
    assert m["gr"] == pytest.approx(2.5)
    assert m["arrival_rate"] == pytest.approx(0.5) and not m["arrival"]


def _arriving_trial():
    """Robot 0 at 1 m/s reaches (within 0.2 m) its goal at step 9 and stops; robot 1 starts at its goal."""
    trial = _quiet_trial()
    track = _line((-5.0, -5.0), (1.0, 0.0))
    track[9:] = track[9]  # x = -4.1: 0.15 m from the goal; step 8 (x = -4.2) is 0.25 m away
    trial["positions"][0] = track
    trial["goals"][0] = (-3.95, -5.0)
    trial["goals"][1] = (5.0, -5.0)
    return trial


def test_arrival_at_known_step_gives_tt_and_arrival_speed():
    trial = _arriving_trial()
    derived = _metrics(trial)
    given = _metrics(trial, arrival_step=np.array([9, 0, -1]))
    for m in (derived, given):
        assert m["arrival"] and m["arrival_rate"] == 1.0
        assert m["tt"] == pytest.approx(0.9)
        assert m["arrival_speed"] == pytest.approx(1.0, rel=1e-4)
        # constant velocity up to arrival: the instantaneous stop is not an acceleration sample
        assert m["acc"] == pytest.approx(0.0, abs=1e-3)
        assert m["gr"] == pytest.approx(0.15 / 2, abs=1e-5)


def test_never_arriving_gives_cap_travel_time():
    trial = _quiet_trial()
    m = _metrics(trial)
    assert not m["arrival"] and m["arrival_rate"] == 0.0
    assert m["tt"] == pytest.approx((T - 1) * DT)
    assert math.isnan(m["arrival_speed"])


def test_personal_space_time():
    trial = _quiet_trial()
    trial["human_positions"][0] = _hold((-5.0, -4.0))  # 1.0 m from robot 0, in [0.45, 1.2)
    m = _metrics(trial)
    assert m["personal_space_s"] == pytest.approx((T - 1) * DT / 2)  # robot 0 all the time, robot 1 never
    assert m["min_human_distance"] == pytest.approx(1.0, abs=1e-5) and not m["rh"]


def test_no_humans_gives_infinite_distance():
    trial = _quiet_trial()
    trial["human_positions"] = np.zeros((0, T, 2), np.float32)
    trial["human_present"] = np.zeros((0, T), bool)
    m = _metrics(trial)
    assert m["min_human_distance"] == math.inf and not m["rh"] and m["personal_space_s"] == 0.0


# ------------------------------------------------------------------ planning, halted


def test_planning_metrics_nan_aware():
    p = planning_metrics([0.5, 2.0, np.nan, np.nan], budget=1.6)
    assert p["tp"] == pytest.approx(2.5) and p["num_planned"] == 2
    assert p["frac_over_budget"] == pytest.approx(0.5)
    assert math.isnan(p["planning_times"][2])
    assert math.isnan(planning_metrics(None)["tp"])
    with pytest.raises(InputError, match="negative"):
        planning_metrics([0.5, -1.0])


def test_trial_metrics_passes_planning_and_halted_through():
    m = _metrics(_quiet_trial(), planning_times=[0.4, 1.7, np.nan], halted=True)
    assert m["tp"] == pytest.approx(2.1) and m["frac_over_budget"] == pytest.approx(0.5)
    assert m["halted"] is True


def test_halted_from_status():
    status = np.full((3, 2), STATUS_OK, np.int32)
    planned = np.array([True, True, False])
    assert not bool(halted_from_status(status, planned))
    status[2, 0] = STATUS_HOLDING  # in a horizon that did not plan: ignored
    assert not bool(halted_from_status(status, planned))
    status[1, 1] = STATUS_HOLDING
    assert bool(halted_from_status(status, planned))
    nf = np.full((3, 2), STATUS_NO_FEASIBLE, np.int32)
    assert not bool(halted_from_status(nf, planned))
    assert bool(halted_from_status(nf, planned, codes=(STATUS_HOLDING, STATUS_NO_FEASIBLE)))
    assert bool(jax.jit(halted_from_status)(status, planned))
    with pytest.raises(InputError, match="planned_flag"):
        halted_from_status(status, planned[:2])


# ------------------------------------------------------------------ jit / vmap / rollout


def test_core_vmaps_and_matches_wrapper():
    trials = [_quiet_trial(), _arriving_trial()]
    stack = lambda key: jnp.stack([jnp.asarray(t[key]) for t in trials])
    fn = jax.jit(jax.vmap(functools.partial(trial_metrics_arrays, world=WorldConfig()),
                          in_axes=(0, 0, 0, 0, 0, None)))
    out = fn(stack("positions"), stack("goals"), stack("robot_mask"), stack("human_positions"),
             stack("human_present"), EMPTY)
    assert isinstance(out, TrialArrays) and out.gr.shape == (2,)
    for k, trial in enumerate(trials):
        single = _metrics(trial)
        assert float(out.gr[k]) == pytest.approx(single["gr"])
        assert float(out.tt[k]) == pytest.approx(single["tt"])
        assert bool(out.arrival[k]) == single["arrival"]


def test_rollout_and_batch_rollout_metrics():
    from mrrd_jax.rolling import Rollout
    from mrrd_jax.world.crowds import Crowd
    from mrrd_jax.world.scenarios import Scenario

    trial = _arriving_trial()
    iters, n = 2, 3
    status = np.zeros((iters, n), np.int32)
    status[:, 2] = STATUS_INACTIVE
    status[0, 1] = STATUS_HOLDING
    ro = Rollout(positions=jnp.asarray(trial["positions"]), arrived=jnp.asarray([True, True, False]),
                 arrival_step=jnp.asarray([9, 0, -1], jnp.int32), planned=jnp.zeros((iters, n, 4, 2)),
                 status=jnp.asarray(status), expansions=jnp.zeros(iters, jnp.int32), solved=jnp.ones(iters, bool),
                 planned_flag=jnp.asarray([True, False]), human_positions=jnp.asarray(trial["human_positions"]),
                 human_present=jnp.asarray(trial["human_present"]))
    sc = Scenario(starts=jnp.asarray(trial["positions"][:, 0]), goals=jnp.asarray(trial["goals"]),
                  robot_mask=jnp.asarray(trial["robot_mask"]), map=EMPTY,
                  crowd=Crowd(positions=jnp.asarray(trial["human_positions"]),
                              present=jnp.asarray(trial["human_present"])))
    single = rollout_metrics(ro, sc, planning_times=[0.3, np.nan])
    assert single["halted"] is True and single["tt"] == pytest.approx(0.9) and single["tp"] == pytest.approx(0.3)
    both = jax.tree.map(lambda a: jnp.stack([a, a]), (ro, sc))
    batch = batch_rollout_metrics(*both, planning_times=[[0.3, np.nan], [0.2, 0.1]])
    assert len(batch) == 2 and batch[0]["halted"] and batch[1]["tp"] == pytest.approx(0.3)
    for key in ("gr", "tt", "acc", "rr", "rh", "ro", "arrival", "min_human_distance"):
        assert batch[0][key] == pytest.approx(single[key])


# ------------------------------------------------------------------ summarize, table


def _trial_dict(**over):
    base = dict(rr=False, rh=False, ro=False, gr=0.1, tt=10.0, acc=0.05, arrival=True, halted=False, tp=3.0,
                planning_times=[1.0, 2.0], min_human_distance=1.0)
    base.update(over)
    return base


def test_summarize_counts_failed_trials():
    trials = [
        _trial_dict(),
        _trial_dict(rr=True, gr=1.0, arrival=False, tt=17.6, halted=True),
        _trial_dict(rh=True, ro=True, gr=0.4, tp=math.nan, planning_times=[np.nan, 0.5], min_human_distance=0.3),
    ]
    s = summarize(trials)
    assert s["count"] == 3
    assert s["rr"] == pytest.approx(1 / 3) and s["rh"] == pytest.approx(1 / 3) and s["ro"] == pytest.approx(1 / 3)
    assert s["sr"] == pytest.approx(1 / 3)
    assert s["gr"] == pytest.approx(0.5)  # failed trials included
    assert s["tt"] == pytest.approx((10 + 17.6 + 10) / 3)
    assert s["tp"] == pytest.approx(3.0)  # NaN skipped
    assert s["arrival"] == pytest.approx(2 / 3) and s["halted"] == pytest.approx(1 / 3)
    assert s["frac_over_budget"] == pytest.approx(2 / 5) and s["num_planned_horizons"] == 5
    assert s["min_human_distance_min"] == pytest.approx(0.3)
    for text in ("0.30 m", "0.45 m", "0.15 m", "5 linear sub-steps"):
        assert text in s["collision_semantics"]


def test_summarize_of_real_trial_dicts():
    m1, m2 = _metrics(_quiet_trial()), _metrics(_arriving_trial())
    s = summarize([m1, m2])
    assert s["gr"] == pytest.approx((m1["gr"] + m2["gr"]) / 2) and s["sr"] == 1.0
    assert math.isnan(s["halted"]) and math.isnan(s["tp"])


def test_summarize_errors():
    with pytest.raises(InputError, match="at least one"):
        summarize([])
    with pytest.raises(InputError, match=r"trials\[1\].*gr"):
        summarize([_trial_dict(), {"rr": False}])


def test_markdown_table():
    s = summarize([_trial_dict(), _trial_dict(rr=True)])
    text = markdown_table(s, paper_row={"rr": 0.0, "rh": 0.04, "sr": 0.96, "gr": 0.50, "tp": 3.7, "tt": 17.6,
                                        "acc": 0.049, "label": "MRRD (paper)"})
    lines = text.strip().splitlines()
    assert len(lines) == 4 and lines[0].startswith("| method | R-R | R-H | R-O | SR |")
    assert lines[2].startswith("| MRRD (paper) | 0.00 | 0.04 | - | 0.96 | 0.50 | 3.7 | 17.6 | 0.049")
    assert lines[3].startswith("| ours | 0.50 | 0.00 | 0.00 | 0.50 | 0.10 | 3.0 | 10.0 | 0.050")
    assert lines[3].rstrip().endswith("| 2 |")
    assert len(markdown_table(s).strip().splitlines()) == 3


# ------------------------------------------------------------------ input errors


def test_bad_inputs_raise_naming_the_field():
    trial = _quiet_trial()
    with pytest.raises(InputError, match="human_positions"):
        trial_metrics(trial["positions"], trial["goals"], trial["robot_mask"], trial["human_positions"][:, :5],
                      trial["human_present"], EMPTY)
    bad = trial["positions"].copy()
    bad[0, 3, 0] = np.nan
    with pytest.raises(InputError, match="positions"):
        trial_metrics(bad, trial["goals"], trial["robot_mask"], trial["human_positions"], trial["human_present"], EMPTY)
    with pytest.raises(InputError, match="robot_mask: no real robot"):
        trial_metrics(trial["positions"], trial["goals"], np.zeros(3, bool), trial["human_positions"],
                      trial["human_present"], EMPTY)
    with pytest.raises(InputError, match="arrival_step"):
        _metrics(trial, arrival_step=np.array([T, 0, -1]))
    with pytest.raises(InputError, match="goals"):
        trial_metrics(trial["positions"], trial["goals"][:2], trial["robot_mask"], trial["human_positions"],
                      trial["human_present"], EMPTY)


def test_json_safe_writes_null_with_a_reason():
    import json

    from mrrd_jax.metrics import NULL_REASONS, SUMMARY_NULL_REASONS, json_safe

    record = {"tp": math.nan, "min_obstacle_sdf": math.inf, "gr": np.float32(0.5), "safety": None,
              "odd": -math.inf, "metrics": {"acc": np.float64("nan"), "planning_times": [0.1, math.nan, math.nan]},
              "walkers": np.int32(3), "shape": np.zeros(2)}
    out = json_safe(record)
    assert out["tp"] is None and out["min_obstacle_sdf"] is None and out["metrics"]["acc"] is None
    assert out["metrics"]["planning_times"] == [0.1, None, None] and out["safety"] is None
    assert out["gr"] == 0.5 and out["walkers"] == 3 and out["shape"] == [0.0, 0.0]
    assert out["nulls"] == {"tp": "no planning call was timed", "min_obstacle_sdf": "no obstacle on the map",
                            "odd": "computed as -inf", "metrics.acc": NULL_REASONS["acc"],
                            "metrics.planning_times": "null entries: horizons in which the planner did not run"}
    json.dumps(out, allow_nan=False)  # strict JSON
    summary = json_safe({"arrival_speed": math.nan}, SUMMARY_NULL_REASONS)
    assert summary["nulls"] == {"arrival_speed": "no trial has a value: no robot arrived"}
    assert json_safe({"x": 1.0}) == {"x": 1.0}  # no "nulls" without a null
    with pytest.raises(InputError, match="record"):
        json_safe([1.0])


def test_summarize_reads_trial_records_back_from_json():
    """Records read from trials.jsonl hold None where a metric had no value (json_safe)."""
    from mrrd_jax.metrics import json_safe

    trial = {"rr": False, "rh": False, "ro": False, "gr": 0.1, "tt": 5.0, "acc": math.nan, "arrival": True,
             "min_human_distance": math.inf, "arrival_speed": 0.3}
    again = summarize([json_safe(trial), json_safe({**trial, "min_human_distance": 0.8})])
    assert again["min_human_distance"] == 0.8 and math.isnan(again["acc"]) and again["arrival_speed"] == 0.3


def test_demo_metrics_json_is_strict():
    import json

    from mrrd_jax.demo import metrics_json

    text = metrics_json({"metrics": {"tp": math.nan, "min_obstacle_sdf": math.inf}, "planning_times_s": [math.nan]})
    data = json.loads(text, parse_constant=lambda token: pytest.fail(f"{token} in metrics.json"))
    assert data["metrics"] == {"tp": None, "min_obstacle_sdf": None}
    assert data["nulls"]["metrics.min_obstacle_sdf"] == "no obstacle on the map"
    assert data["nulls"]["planning_times_s"].startswith("null entries")
