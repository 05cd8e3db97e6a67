"""Scenario sampling: start/goal constraints, batched trials, errors."""

from __future__ import annotations

import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from mrrd_jax.world.crowds import CrowdError
from mrrd_jax.world.maps import MapError, get_map, sdf
from mrrd_jax.world.scenarios import Scenario, ScenarioError, make_scenarios, sample_starts_goals


def _data_root() -> Path | None:
    env = os.environ.get("MRRD_DATA")
    root = Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared" / "data" / "eth_ucy"
    return root if root.is_dir() else None


def _min_gap(points: np.ndarray) -> float:
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    d[np.arange(len(points)), np.arange(len(points))] = np.inf
    return float(d.min())


def _check_constraints(starts, goals, m, humans, present, n_robots):
    starts, goals = np.asarray(starts)[:n_robots], np.asarray(goals)[:n_robots]
    dist = np.linalg.norm(goals - starts, axis=1)
    assert np.all((dist >= 7.0 - 1e-4) & (dist <= 12.0 + 1e-4)), dist
    assert np.asarray(sdf(m, jnp.asarray(starts))).min() >= 0.4 - 1e-5
    assert np.asarray(sdf(m, jnp.asarray(goals))).min() >= 0.4 - 1e-5
    assert np.abs(starts).max() <= 9.5 + 1e-5 and np.abs(goals).max() <= 9.5 + 1e-5
    humans = np.asarray(humans)[np.asarray(present)]
    if len(humans):
        gap = np.linalg.norm(starts[:, None] - humans[None], axis=-1)
        assert gap.min() >= 1.0 - 1e-5
    if n_robots > 1:
        assert _min_gap(starts) >= 1.0 - 1e-5 and _min_gap(goals) >= 1.0 - 1e-5


def _humans(n: int = 15, seed: int = 0):
    pos = np.random.default_rng(seed).uniform(-7.0, 7.0, size=(n + 3, 2))
    present = np.arange(n + 3) < n  # the last 3 slots are padding
    return pos, present


def test_sample_starts_goals_meets_every_constraint():
    m = get_map("spheres")
    humans, present = _humans()
    starts, goals = sample_starts_goals(np.random.default_rng(1), 15, m, humans, present)
    assert starts.shape == (15, 2) and goals.shape == (15, 2)
    _check_constraints(starts, goals, m, humans, present, 15)


def test_sample_starts_goals_deterministic_in_rng():
    m = get_map("simple")
    humans, present = _humans()
    a = sample_starts_goals(np.random.default_rng(5), 6, m, humans, present)
    b = sample_starts_goals(np.random.default_rng(5), 6, m, humans, present)
    c = sample_starts_goals(np.random.default_rng(6), 6, m, humans, present)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])


def test_sample_starts_goals_impossible_requests():
    m = get_map("spheres")
    humans, present = _humans()
    # 40 discs of diameter 4 m cannot be packed with centres in a 19 m square
    with pytest.raises(ScenarioError, match=r"40 robots with 7-12 m separation on map 'spheres': could only place \d+ after 2000 tries for robot \d+; tightest constraint 'start spacing >= 4 m'"):
        sample_starts_goals(np.random.default_rng(0), 40, m, humans, present, robot_spacing=4.0, map_name="spheres")
    with pytest.raises(ScenarioError, match="cannot fit on map 'spheres'"):
        sample_starts_goals(np.random.default_rng(0), 2, m, humans, present, min_dist=30.0, max_dist=35.0, map_name="spheres")
    with pytest.raises(ScenarioError, match="min_dist <= max_dist"):
        sample_starts_goals(np.random.default_rng(0), 2, m, humans, present, min_dist=9.0, max_dist=8.0)
    with pytest.raises(ScenarioError, match="n_robots"):
        sample_starts_goals(np.random.default_rng(0), 0, m, humans, present)
    with pytest.raises(ScenarioError, match="human_present has 2 entries for 18"):
        sample_starts_goals(np.random.default_rng(0), 2, m, humans, present[:2])


def _small(seed=0, **kw):
    args = dict(steps=40, capacity=12, n_humans=(4, 8))
    args.update(kw)
    return make_scenarios(seed, 2, 4, "spheres", "social_force", **args)


def test_make_scenarios_social_force_shapes_constraints_and_determinism():
    sc = _small(robot_capacity=6)
    assert isinstance(sc, Scenario)
    assert sc.starts.shape == (2, 6, 2) and sc.goals.shape == (2, 6, 2) and sc.robot_mask.shape == (2, 6)
    np.testing.assert_array_equal(sc.robot_mask, np.arange(6)[None].repeat(2, 0) < 4)
    np.testing.assert_array_equal(sc.num_robots, [4, 4])
    assert sc.map.circles.shape[0] == 2 and sc.map.bounds.shape == (2, 4)
    assert sc.crowd.positions.shape == (2, 12, 40, 2) and sc.crowd.present.shape == (2, 12, 40)
    counts = np.asarray(sc.crowd.present[:, :, 0].sum(axis=1))
    assert np.all((counts >= 4) & (counts <= 8))
    m = get_map("spheres")
    for t in range(2):
        _check_constraints(sc.starts[t], sc.goals[t], m, sc.crowd.positions[t, :, 0], sc.crowd.present[t, :, 0], 4)
    np.testing.assert_array_equal(sc.starts[:, 4:], 0.0)
    again = _small(robot_capacity=6)
    np.testing.assert_array_equal(again.starts, sc.starts)
    np.testing.assert_array_equal(again.crowd.positions, sc.crowd.positions)
    other = _small(seed=1, robot_capacity=6)
    assert not np.array_equal(other.starts, sc.starts)


@pytest.mark.skipif(_data_root() is None, reason="ETH/UCY data folder not available")
def test_make_scenarios_ucy():
    sc = make_scenarios(7, 3, 5, "spheres_sparse", "ucy", data_root=_data_root())
    slots = sc.crowd.positions.shape[1]  # sized to every walker of the picked windows (a multiple of 16)
    assert sc.starts.shape == (3, 5, 2) and sc.crowd.positions.shape == (3, slots, 208, 2) and slots % 16 == 0
    assert sc.reactive is None
    counts = np.asarray(sc.crowd.present[:, :, 0].sum(axis=1))
    assert np.all((counts >= 10) & (counts <= 20))
    m = get_map("spheres_sparse")
    for t in range(3):
        _check_constraints(sc.starts[t], sc.goals[t], m, sc.crowd.positions[t, :, 0], sc.crowd.present[t, :, 0], 5)
    again = make_scenarios(7, 3, 5, "spheres_sparse", "ucy", data_root=_data_root())
    np.testing.assert_array_equal(again.goals, sc.goals)
    np.testing.assert_array_equal(again.crowd.positions, sc.crowd.positions)


def test_make_scenarios_errors(tmp_path):
    with pytest.raises(MapError, match="unknown map 'atlantis'"):
        make_scenarios(0, 1, 2, "atlantis", "social_force")
    with pytest.raises(ScenarioError, match="unknown crowd_kind 'zombies'"):
        make_scenarios(0, 1, 2, "empty", "zombies")
    with pytest.raises(CrowdError, match="data folder not found"):
        make_scenarios(0, 1, 2, "empty", "ucy", data_root=tmp_path / "missing")
    with pytest.raises(ScenarioError, match="robot_capacity"):
        make_scenarios(0, 1, 3, "empty", "social_force", robot_capacity=2)
    with pytest.raises(ScenarioError, match="exceeds the human capacity"):
        make_scenarios(0, 1, 2, "empty", "social_force", n_humans=(10, 30), capacity=24)
    with pytest.raises(ScenarioError, match=r"trial 0: 40 robots .* could only place"):
        make_scenarios(0, 1, 40, "spheres", "social_force", steps=5, capacity=4, n_humans=(2, 2), robot_spacing=4.0)


def test_scenes_pick_the_recordings_of_a_replay_only():
    with pytest.raises(ScenarioError, match="scenes=\\['eth'\\] picks the recordings of crowd_kind 'ucy'"):
        make_scenarios(0, 1, 2, "empty", "social_force", scenes=("eth",))
