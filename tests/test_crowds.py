"""Crowds: slicing and masks, the UCY replay catalogue, the social-force simulator and the
human motion predictors."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mrrd_jax.data.eth_ucy import Track
from mrrd_jax.world.crowds import (
    Crowd,
    CrowdError,
    SceneTimeline,
    build_timelines,
    empty_crowd,
    walk_in_out,
    CAPACITY_BUCKET,
    ucy_catalogue,
    ucy_windows,
)
from mrrd_jax.config import ReplayEntryConfig
from mrrd_jax.world.maps import get_map, make_map, sdf
from mrrd_jax.world.predictors import (
    PREDICTORS,
    get_predictor,
    predict_constant_velocity,
    predict_perfect,
)
from mrrd_jax.world.social_force import (
    SocialForceParams,
    init_social_force,
    simulate_social_force,
    social_force_step,
)


def _data_root() -> Path | None:
    env = os.environ.get("MRRD_DATA")
    root = Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared" / "data" / "eth_ucy"
    return root if root.is_dir() else None


needs_data = pytest.mark.skipif(_data_root() is None, reason="ETH/UCY data folder not available")


def _ramp_crowd(m: int = 3, t: int = 10) -> Crowd:
    """positions[i, k] = (k, 10 i); present everywhere except human 1 before step 4."""
    k = jnp.arange(t, dtype=jnp.float32)
    pos = jnp.stack([jnp.broadcast_to(k, (m, t)), jnp.broadcast_to(10.0 * jnp.arange(m)[:, None], (m, t))], axis=-1)
    present = jnp.ones((m, t), bool).at[1, :4].set(False)
    return Crowd(positions=pos, present=present)


# ---------------------------------------------------------------------------------------
# Crowd and slicing
# ---------------------------------------------------------------------------------------


def test_empty_crowd_is_absent_and_finite():
    c = empty_crowd(4, 7)
    assert c.positions.shape == (4, 7, 2) and not bool(c.present.any())
    assert bool(jnp.all(jnp.isfinite(c.positions)))


# ---------------------------------------------------------------------------------------
# Replay timelines from tracks (no data needed)
# ---------------------------------------------------------------------------------------


def test_build_timelines_aligns_recentres_and_holds_placeholders():
    dt = 0.1
    a = Track("s", 1, np.arange(5) * dt + 1.0, np.stack([np.arange(5.0), np.zeros(5)], axis=1))  # steps 10-14
    b = Track("s", 2, np.arange(3) * dt + 1.2, np.array([[0.0, 4.0], [0.0, 5.0], [0.0, 6.0]]))  # steps 12-14
    (tl,) = build_timelines([b, a], dt)
    assert tl.first_step == 10 and tl.present.shape == (2, 5)
    np.testing.assert_array_equal(tl.ped_ids, [1, 2])
    np.testing.assert_array_equal(tl.present[1], [False, False, True, True, True])
    # occupied box x in [0, 4], y in [0, 6] -> centre (2, 3) moves to the origin
    np.testing.assert_allclose(tl.positions[0, :, 0], np.arange(5.0) - 2.0)
    np.testing.assert_allclose(tl.positions[1, 2], [-2.0, 1.0])
    # before entering, ped 2 holds its first known position
    np.testing.assert_allclose(tl.positions[1, 0], [-2.0, 1.0])


def test_build_timelines_merges_split_pieces_into_one_row():
    dt = 0.1
    p1 = Track("s", 7, np.array([0.0, 0.1]), np.array([[0.0, 0.0], [1.0, 0.0]]))
    p2 = Track("s", 7, np.array([0.4, 0.5]), np.array([[4.0, 0.0], [5.0, 0.0]]))
    (tl,) = build_timelines([p1, p2], dt)
    np.testing.assert_array_equal(tl.present[0], [True, True, False, False, True, True])
    np.testing.assert_allclose(tl.positions[0, 2:4, 0], [1.0 - 2.5, 1.0 - 2.5])  # held across the gap


# ---------------------------------------------------------------------------------------
# Walk-in / walk-out replay entry (no data needed)
# ---------------------------------------------------------------------------------------


def _line_timeline(rows, n_steps: int = 100, dt: float = 0.1) -> SceneTimeline:
    """One row per (first, last, start_xy, velocity): a straight walker recorded over steps
    first..last of an n_steps clock (placeholders hold the nearest recorded position)."""
    pos = np.zeros((len(rows), n_steps, 2))
    present = np.zeros((len(rows), n_steps), bool)
    for i, (first, last, start, vel) in enumerate(rows):
        k = np.arange(first, last + 1)
        pos[i, k] = np.asarray(start, float) + np.outer(k - first, vel) * dt
        present[i, k] = True
        pos[i, :first] = pos[i, first]
        pos[i, last + 1:] = pos[i, last]
    return SceneTimeline(scene="s", ped_ids=np.arange(len(rows)), positions=pos, present=present, first_step=0)


def test_walk_in_out_extends_a_straight_walker_and_keeps_the_recording():
    tl = _line_timeline([(30, 60, (-2.0, 0.0), (1.0, 0.0))])
    out = walk_in_out(tl, get_map("empty"), config=ReplayEntryConfig(lead=2.0))
    np.testing.assert_array_equal(out.recorded, tl.present)
    np.testing.assert_array_equal(out.recorded_present, tl.present)
    np.testing.assert_array_equal(out.present[0], (np.arange(100) >= 10) & (np.arange(100) <= 80))  # 2 s each way
    np.testing.assert_allclose(out.positions[0, 10:81, 0], -2.0 + (np.arange(10, 81) - 30) * 0.1, atol=1e-9)
    np.testing.assert_allclose(out.positions[0, :, 1], 0.0)
    np.testing.assert_array_equal(out.positions[0, 30:61], tl.positions[0, 30:61])  # recorded steps untouched
    np.testing.assert_allclose(out.positions[0, :10], np.broadcast_to(out.positions[0, 10], (10, 2)))  # placeholders hold the nearest


def test_walk_in_out_stops_at_the_bounds_the_clock_and_obstacles():
    m = make_map(circles=[[0.0, 5.0, 1.0]])
    tl = _line_timeline([
        (5, 40, (0.0, 0.0), (1.0, 0.0)),  # entry cut by the clock's first step (5 steps back)
        (10, 20, (8.0, -3.0), (1.0, 0.0)),  # exit at x = 9.0 m: walks out to 1 m beyond the bounds
        (50, 60, (0.0, 2.5), (0.0, 0.5)),  # comes from behind the circle (edge at y = 4.0, +0.3 m radius)
        (40, 45, (1.0, 1.0), (0.0, 0.0)),  # a standing walker stands there for the whole lead
    ], n_steps=120)
    out = walk_in_out(tl, m, config=ReplayEntryConfig(lead=3.0, outside=1.0))
    assert out.present[0].argmax() == 0 and out.present[0, 41:71].all() and not out.present[0, 71:].any()
    exit_x = out.positions[1, out.present[1]][:, 0]
    assert exit_x.max() <= 11.0 + 1e-9 and exit_x.max() > 11.0 - 0.1 - 1e-9
    assert out.present[2].argmax() == 20  # 3 s of walk-in from y = 1.0 m (clear of the circle)
    np.testing.assert_allclose(out.positions[2, 20], [0.0, 1.0], atol=1e-9)
    exit_y = out.positions[2, out.present[2]][:, 1]
    assert exit_y.max() <= 4.0 - 0.3 + 1e-9 and exit_y.max() > 4.0 - 0.3 - 0.05 - 1e-9  # stops before the circle
    np.testing.assert_array_equal(out.present[3], (np.arange(120) >= 10) & (np.arange(120) <= 75))
    np.testing.assert_allclose(out.positions[3, out.present[3]], 1.0)
    clear = np.asarray(sdf(m, jnp.asarray(out.positions[out.present], jnp.float32)))
    assert clear.min() >= 0.3 - 1e-6  # no extended place within a human radius of the obstacle


def test_walk_in_out_clips_the_speed_and_refuses_split_tracks():
    tl = _line_timeline([(20, 30, (0.0, 0.0), (6.0, 0.0))])  # a 6 m/s track end (noise)
    out = walk_in_out(tl, None, config=ReplayEntryConfig(lead=1.0, max_speed=2.0))
    steps = np.diff(out.positions[0, 10:21, 0])
    np.testing.assert_allclose(steps, 0.2, atol=1e-9)  # 2 m/s walk-in
    split = _line_timeline([(10, 20, (0.0, 0.0), (1.0, 0.0))])
    split.present[0, 15] = False
    with pytest.raises(CrowdError, match="one contiguous recorded run"):
        walk_in_out(split, None)
    with pytest.raises(CrowdError, match="entry='jump'"):
        ucy_catalogue(None, 2, entry="jump")


# ---------------------------------------------------------------------------------------
# UCY catalogue (needs data)
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def spheres_catalogue():
    root = _data_root()
    if root is None:
        pytest.skip("ETH/UCY data folder not available")
    return ucy_catalogue(root, 12, m=get_map("spheres"), seed=3)


@needs_data
def test_catalogue_shapes_counts_and_masks(spheres_catalogue):
    c = spheres_catalogue
    slots = c.positions.shape[1]
    assert c.positions.shape == (12, slots, 208, 2) and c.present.shape == (12, slots, 208)
    assert slots % CAPACITY_BUCKET == 0
    walkers = np.asarray(c.present.any(axis=2).sum(axis=1))
    assert walkers.max() > slots - CAPACITY_BUCKET  # the smallest bucket that holds the busiest window
    assert bool(jnp.all(jnp.isfinite(c.positions)))
    n0 = np.asarray(c.present[:, :, 0].sum(axis=1))
    assert np.all((n0 >= 10) & (n0 <= 20)), n0
    # slots are ordered by entry: everyone present at step 0 comes first
    present = np.asarray(c.present)
    for w in range(12):
        assert present[w, : n0[w], 0].all() and not present[w, n0[w] :, 0].any()
    # a slot never present is a pure padding slot at the origin
    never = ~present.any(axis=2)
    assert np.all(np.asarray(c.positions)[never] == 0.0)


@needs_data
def test_catalogue_humans_move_at_data_speeds(spheres_catalogue):
    pos = np.asarray(spheres_catalogue.positions)
    present = np.asarray(spheres_catalogue.present)
    both = present[..., 1:] & present[..., :-1]
    speed = np.linalg.norm(np.diff(pos, axis=2), axis=-1) / 0.1
    assert 0.5 <= np.median(speed[both]) <= 1.6
    # absent steps are held still (finite placeholders), never fly around
    neither = ~present[..., 1:] & ~present[..., :-1]
    assert np.all(speed[neither] == 0.0)


@needs_data
def test_catalogue_humans_clear_of_obstacles_and_inside_bounds(spheres_catalogue):
    m = get_map("spheres")
    present = np.asarray(spheres_catalogue.present)
    pos = np.asarray(spheres_catalogue.positions)[present]
    assert np.asarray(sdf(m, jnp.asarray(pos))).min() >= 0.3
    assert np.abs(pos).max() <= 10.0 - 0.3


@needs_data
def test_catalogue_reproducible_under_seed(spheres_catalogue):
    root = _data_root()
    again = ucy_catalogue(root, 12, m=get_map("spheres"), seed=3)
    np.testing.assert_array_equal(again.positions, spheres_catalogue.positions)
    np.testing.assert_array_equal(again.present, spheres_catalogue.present)
    other = ucy_catalogue(root, 12, m=get_map("spheres"), seed=4)
    assert not np.array_equal(other.positions, spheres_catalogue.positions)


@needs_data
def test_catalogue_every_scene_gives_candidates_and_too_many_windows_fail():
    root = _data_root()
    _, windows = ucy_windows(root)
    scenes = {w.scene for w in windows}
    assert {"zara1", "zara2"} <= scenes and any(s.startswith("univ/") for s in scenes)
    with pytest.raises(CrowdError, match="give only"):
        ucy_catalogue(root, 100000)


def test_catalogue_missing_or_malformed_data_folder(tmp_path):
    with pytest.raises(CrowdError, match="data folder not found"):
        ucy_catalogue(tmp_path / "nowhere", 2)
    with pytest.raises(CrowdError, match="cannot load scene 'zara1'"):
        ucy_catalogue(tmp_path, 2)  # folder exists, files missing
    (tmp_path / "zara1").mkdir()
    (tmp_path / "zara1" / "crowds_zara01.txt").write_text("0 1 2.0\n")
    with pytest.raises(CrowdError, match="expected 4 numeric columns"):
        ucy_catalogue(tmp_path, 2, scenes=("zara1",))


def test_catalogue_rejects_bad_arguments():
    with pytest.raises(CrowdError, match="n_windows"):
        ucy_catalogue(None, 0)
    with pytest.raises(CrowdError, match="exceeds capacity"):
        ucy_catalogue(None, 2, max_humans=30, capacity=24)


@needs_data
def test_catalogue_keeps_every_walker_or_refuses(spheres_catalogue):
    """Every person who walks through a picked window has a slot (the former fixed 24 slots dropped
    the later entrants silently); a capacity too small for them is an error naming the window."""
    root = _data_root()
    _, windows = ucy_windows(root, m=get_map("spheres"))
    most = max(w.humans.size for w in windows)
    assert most > 24 and all(w.truncated == 0 for w in windows)
    walkers = np.asarray(spheres_catalogue.present.any(axis=2).sum(axis=1))
    assert walkers.max() > 24
    with pytest.raises(CrowdError, match="people walk through the window"):
        ucy_catalogue(root, 12, m=get_map("spheres"), seed=3, capacity=24)


@needs_data
def test_walk_in_replay_picks_the_same_windows_with_every_recorded_walker():
    """--replay-entry walk changes how walkers enter, not which windows are replayed: the same
    candidates (scene, start, humans at the first step) and every recorded walker still there;
    a walker who enters after the first step comes in from beyond the map's bounds or from behind
    an obstacle (or after the whole lead), never out of nowhere in the middle."""
    root = _data_root()
    m = get_map("spheres")
    kw = dict(steps=120, stride=40, scenes=("zara1",), m=m)
    _, recorded = ucy_windows(root, **kw)
    timelines, walking = ucy_windows(root, entry="walk", **kw)
    assert [(w.scene, w.start_step, w.n_initial) for w in recorded] == [(w.scene, w.start_step, w.n_initial) for w in walking]
    assert all(set(a.humans) <= set(b.humans) for a, b in zip(recorded, walking))
    assert sum(b.humans.size for b in walking) > sum(a.humans.size for a in recorded)  # walkers passing by, too
    (tl,) = timelines
    entered = tl.present[:, 1:] & ~tl.present[:, :-1]
    rows, steps = np.nonzero(entered)
    walked = tl.recorded[rows, steps + 1] == False  # noqa: E712 -- entries the walk-in made
    lead = int(round(ReplayEntryConfig().lead / 0.1))
    first = np.argmax(tl.recorded, axis=1)
    cut_by_lead = first[rows] - (steps + 1) == lead
    edge = np.asarray(sdf(m, jnp.asarray(tl.positions[rows, steps + 1], jnp.float32)))
    near_bounds = np.abs(tl.positions[rows, steps + 1]).max(axis=1) > 10.0 + ReplayEntryConfig().outside - 0.25
    assert walked.sum() > 0.5 * rows.size
    # recorded entries too: one that is not walked in begins next to an obstacle (its first step back is not clear)
    assert np.all(cut_by_lead | near_bounds | (edge < 0.3 + 0.25))


# ---------------------------------------------------------------------------------------
# Social force
# ---------------------------------------------------------------------------------------


def _pairwise_min(positions: np.ndarray) -> float:
    """Smallest centre distance over time between different humans; positions (M, T, 2)."""
    d = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    d[np.arange(len(positions)), np.arange(len(positions))] = np.inf
    return float(d.min())


@pytest.fixture(scope="module")
def sf_run():
    return simulate_social_force(jax.random.PRNGKey(0), 10, 200, get_map("spheres"), SocialForceParams(), 12)


def test_social_force_humans_keep_apart_and_obey_speed(sf_run):
    pos = np.asarray(sf_run.positions)
    assert pos.shape == (12, 200, 2)
    assert np.all(np.isfinite(pos))
    present = np.asarray(sf_run.present)
    assert present[:10].all() and not present[10:].any()
    humans = pos[:10]
    assert _pairwise_min(humans) > 0.3
    speed = np.linalg.norm(np.diff(humans, axis=1), axis=-1) / 0.1
    assert speed.max() <= 2.0 + 1e-4
    assert 0.8 < np.median(speed) < 1.6
    assert np.asarray(sdf(get_map("spheres"), jnp.asarray(humans))).min() > 0.0
    assert np.abs(humans).max() <= 10.0 - 0.3 + 1e-5
    # padding slots never move
    assert np.all(pos[10:] == pos[10:, :1])


def test_social_force_deterministic_and_vmappable(sf_run):
    m = get_map("spheres")
    again = simulate_social_force(jax.random.PRNGKey(0), 10, 200, m, SocialForceParams(), 12)
    np.testing.assert_array_equal(again.positions, sf_run.positions)
    keys = jax.random.split(jax.random.PRNGKey(1), 2)
    counts = jnp.array([3, 5])
    batch = jax.vmap(lambda k, n: simulate_social_force(k, n, 20, m, SocialForceParams(), 6))(keys, counts)
    assert batch.positions.shape == (2, 6, 20, 2)
    np.testing.assert_array_equal(batch.present[:, :, 0].sum(axis=1), [3, 5])
    single = simulate_social_force(keys[1], 5, 20, m, SocialForceParams(), 6)
    np.testing.assert_allclose(batch.positions[1], single.positions, atol=1e-5)
    assert not np.allclose(batch.positions[0], batch.positions[1])


def test_init_social_force_spacing_and_clearance():
    m = get_map("spheres")
    s = init_social_force(jax.random.PRNGKey(2), 20, 24, m, SocialForceParams(), min_spacing=1.0)
    pos = np.asarray(s.pos)[:20]
    assert _pairwise_min(pos[:, None]) >= 1.0
    assert np.asarray(sdf(m, s.pos[:20])).min() >= 0.3
    assert np.asarray(sdf(m, s.goal[:20])).min() >= 0.3
    np.testing.assert_array_equal(s.present, np.arange(24) < 20)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(s.vel)[:20], axis=1), np.asarray(s.desired_speed)[:20], rtol=1e-5)
    with pytest.raises(ValueError, match="n_humans=30"):
        init_social_force(jax.random.PRNGKey(2), 30, 24, m)


def _walker(goal_x: float = 9.0):
    """One human at the origin walking along +x at 1.3 m/s towards (goal_x, 0)."""
    m = get_map("empty")
    s = init_social_force(jax.random.PRNGKey(0), 1, 1, m)
    s = s.replace(
        pos=jnp.zeros((1, 2)),
        vel=jnp.array([[1.3, 0.0]]),
        goal=jnp.array([[goal_x, 0.0]]),
        desired_speed=jnp.array([1.3]),
    )
    return s, m


_step = jax.jit(social_force_step)


def test_social_force_robot_repulsion_only_when_enabled():
    s, m = _walker()
    robot = jnp.array([[0.6, 0.05]])
    ignore = _step(s, SocialForceParams(), m, robot, jnp.array([True]))
    free = _step(s, SocialForceParams(), m, jnp.zeros((1, 2)), jnp.array([False]))
    np.testing.assert_allclose(ignore.pos, free.pos, atol=1e-6)
    np.testing.assert_allclose(free.pos, [[0.13, 0.0]], atol=1e-5)  # already at desired speed
    react = _step(s, SocialForceParams(robot_strength=5.0), m, robot, jnp.array([True]))
    assert float(react.vel[0, 0]) < 1.3 - 0.1  # slowed down by the robot ahead
    masked = _step(s, SocialForceParams(robot_strength=5.0), m, robot, jnp.array([False]))
    np.testing.assert_allclose(masked.pos, free.pos, atol=1e-6)


def test_social_force_redraws_reached_goal():
    s, m = _walker(goal_x=0.2)
    nxt = _step(s, SocialForceParams(), m, jnp.zeros((1, 2)), jnp.array([False]))
    assert float(jnp.linalg.norm(nxt.goal[0] - jnp.array([0.2, 0.0]))) > 1e-3
    assert float(jnp.abs(nxt.goal).max()) <= 9.0


# ---------------------------------------------------------------------------------------
# Predictors
# ---------------------------------------------------------------------------------------


def test_predict_perfect_is_the_timeline_window_and_masks_past_the_end():
    c = _ramp_crowd()
    pos, present = jax.jit(predict_perfect, static_argnums=2)(c, jnp.int32(2), 4)
    np.testing.assert_array_equal(pos, c.positions[:, 2:6])
    np.testing.assert_array_equal(present, c.present[:, 2:6])
    pos, present = predict_perfect(c, 8, 4)
    np.testing.assert_array_equal(present[0], [True, True, False, False])
    np.testing.assert_array_equal(pos[0, :, 0], [8, 9, 9, 9])


def test_constant_velocity_extrapolates_straight_walker_exactly():
    t = np.arange(40)
    walker = np.stack([0.1 * 1.2 * t - 3.0, 0.1 * -0.5 * t + 1.0], axis=-1)  # 1.2, -0.5 m/s
    c = Crowd(positions=jnp.asarray(walker[None], jnp.float32), present=jnp.ones((1, 40), bool))
    pos, present = jax.jit(predict_constant_velocity, static_argnums=2)(c, jnp.int32(5), 32)
    np.testing.assert_allclose(pos[0], walker[5:37], atol=1e-5)
    assert bool(present.all())
    pos, _ = jax.jit(predict_constant_velocity, static_argnums=2)(c, jnp.int32(0), 32)  # first plan of a trial
    np.testing.assert_allclose(pos[0], walker[:32], atol=1e-5)


def test_constant_velocity_entry_and_absence():
    c = _ramp_crowd()  # human 1 enters at step 4
    pos, present = predict_constant_velocity(c, 4, 3)
    np.testing.assert_allclose(pos[1], [[4, 10], [4, 10], [4, 10]])  # just entered: zero velocity
    np.testing.assert_allclose(pos[0, :, 0], [4, 5, 6])
    assert bool(present.all())
    _, present = predict_constant_velocity(c, 2, 3)
    assert not bool(present[1].any())
    pos, _ = predict_constant_velocity(c, 0, 3)  # no past at t = 0: the velocity of steps 0 -> 1
    np.testing.assert_allclose(pos[0, :, 0], [0, 1, 2])


def test_get_predictor():
    assert get_predictor("perfect") is predict_perfect
    assert set(PREDICTORS) == {"perfect", "constant_velocity", "learned", "learned_samples", "learned_blend"}
    with pytest.raises(ValueError, match="unknown predictor 'oracle'"):
        get_predictor("oracle")
    with pytest.raises(ValueError, match="horizon"):
        predict_perfect(_ramp_crowd(), 0, 0)
