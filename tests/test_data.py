"""Tests of mrrd_jax.data: readers, scene registry, resampling, synthetic walks, windows."""

from __future__ import annotations

import json
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mrrd_jax.data import (
    EVAL_SCENES,
    EXTRA_TRAIN_SCENES,
    SCENES,
    TRAIN_SCENES,
    DataError,
    Track,
    build_bank,
    find_data_root,
    load_scene,
    read_four_column,
    read_obsmat,
    resample_track,
    resample_tracks,
    sample_windows,
    synthetic_tracks,
    urgency_reach_counts,
)
from mrrd_jax.data import eth_ucy
from mrrd_jax.data.report import data_report, main as report_main, step_speeds


def _write(path: Path, rows) -> Path:
    path.write_text("".join("\t".join(str(v) for v in row) + "\n" for row in rows))
    return path


def _real_data_root() -> Path:
    env = os.environ.get("MRRD_DATA")
    root = Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared" / "data" / "eth_ucy"
    if not root.is_dir():
        pytest.skip(f"real pedestrian data not found at {root}")
    return root


# ----------------------------------------------------------------------------------------------
# Four-column and obsmat readers
# ----------------------------------------------------------------------------------------------


def test_four_column_times_positions_and_tracks(tmp_path):
    f = _write(
        tmp_path / "scene.txt",
        [
            (0.0, 1.0, 0.0, 0.0),
            (0.0, 2.0, 5.0, 5.0),
            (10.0, 1.0, 0.5, 0.0),
            (10.0, 2.0, 5.0, 5.5),
            (20.0, 1.0, 1.0, 0.0),
        ],
    )
    tracks = read_four_column(f, frame_dt=0.4)
    assert [tr.ped_id for tr in tracks] == [1, 2]
    assert all(tr.scene == "scene" for tr in tracks)
    np.testing.assert_allclose(tracks[0].t, [0.0, 0.4, 0.8])
    np.testing.assert_allclose(tracks[0].xy, [[0, 0], [0.5, 0], [1.0, 0]])
    np.testing.assert_allclose(tracks[1].t, [0.0, 0.4])
    np.testing.assert_allclose(tracks[1].xy, [[5, 5], [5, 5.5]])


def test_four_column_other_step_and_dt_and_scene_name(tmp_path):
    f = _write(tmp_path / "a.txt", [(780, 3, 1.0, 2.0), (786, 3, 2.0, 2.0), (792, 3, 3.0, 2.0)])
    (track,) = read_four_column(f, frame_dt=0.5, expected_frame_step=6, scene="custom")
    assert track.scene == "custom" and track.ped_id == 3
    np.testing.assert_allclose(track.t, [780 / 6 * 0.5, 786 / 6 * 0.5, 792 / 6 * 0.5])
    assert track.duration == pytest.approx(1.0)


def test_four_column_infers_step_when_none(tmp_path):
    f = _write(tmp_path / "a.txt", [(0, 1, 0, 0), (6, 1, 1, 0), (12, 1, 2, 0), (0, 2, 0, 0), (6, 2, 0, 1)])
    tracks = read_four_column(f, frame_dt=0.4, expected_frame_step=None)
    np.testing.assert_allclose(tracks[0].t, [0.0, 0.4, 0.8])


def test_four_column_splits_tracks_at_gaps(tmp_path):
    rows = [(0, 7, 0.0, 0.0), (10, 7, 1.0, 0.0), (40, 7, 2.0, 0.0), (50, 7, 3.0, 0.0), (60, 7, 4.0, 0.0)]
    tracks = read_four_column(_write(tmp_path / "gap.txt", rows), frame_dt=0.4)
    assert len(tracks) == 2
    assert all(tr.ped_id == 7 for tr in tracks)
    np.testing.assert_allclose(tracks[0].t, [0.0, 0.4])
    np.testing.assert_allclose(tracks[1].t, [1.6, 2.0, 2.4])
    np.testing.assert_allclose(tracks[1].xy[:, 0], [2.0, 3.0, 4.0])


def test_four_column_sorts_frames_within_a_pedestrian(tmp_path):
    rows = [(20, 1, 2.0, 0.0), (0, 1, 0.0, 0.0), (10, 1, 1.0, 0.0)]
    (track,) = read_four_column(_write(tmp_path / "u.txt", rows), frame_dt=0.4)
    np.testing.assert_allclose(track.xy[:, 0], [0.0, 1.0, 2.0])


def test_four_column_rejects_off_step_and_duplicate_frames(tmp_path):
    f = _write(tmp_path / "off.txt", [(0, 1, 0, 0), (10, 1, 1, 0), (15, 1, 2, 0)])
    with pytest.raises(DataError, match=r"off\.txt:3: pedestrian 1 frame 15.*frame step of 10"):
        read_four_column(f, frame_dt=0.4)
    f = _write(tmp_path / "dup.txt", [(0, 1, 0, 0), (0, 1, 1, 0)])
    with pytest.raises(DataError, match=r"dup\.txt:2: pedestrian 1 frame 0"):
        read_four_column(f, frame_dt=0.4)


def test_four_column_malformed_row_names_file_and_line(tmp_path):
    f = tmp_path / "bad.txt"
    f.write_text("0\t1\t0.0\t0.0\n10\t1\t0.5\n")
    with pytest.raises(DataError, match=r"bad\.txt:2: expected 4 numeric columns, got 3"):
        read_four_column(f, frame_dt=0.4)
    f.write_text("0\t1\t0.0\t0.0\n\n10\t1\tabc\t0.0\n")
    with pytest.raises(DataError, match=r"bad\.txt:3: non-numeric"):
        read_four_column(f, frame_dt=0.4)
    f.write_text("0\t1.5\t0.0\t0.0\n")
    with pytest.raises(DataError, match=r"bad\.txt:1: ped_id must be an integer"):
        read_four_column(f, frame_dt=0.4)


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_four_column_nan_inf_names_file_and_line(tmp_path, bad):
    f = tmp_path / "nan.txt"
    f.write_text(f"0\t1\t0.0\t0.0\n10\t1\t1.0\t0.0\n20\t1\t{bad}\t0.0\n")
    with pytest.raises(DataError, match=r"nan\.txt:3: NaN or infinite"):
        read_four_column(f, frame_dt=0.4)


def test_four_column_empty_and_missing_file(tmp_path):
    f = tmp_path / "empty.txt"
    f.write_text("\n  \n")
    with pytest.raises(DataError, match=r"empty\.txt: file is empty"):
        read_four_column(f, frame_dt=0.4)
    with pytest.raises(DataError, match=r"nothere\.txt: file not found"):
        read_four_column(tmp_path / "nothere.txt", frame_dt=0.4)


def test_four_column_rejects_bad_frame_dt(tmp_path):
    f = _write(tmp_path / "a.txt", [(0, 1, 0, 0), (10, 1, 1, 0)])
    with pytest.raises(DataError, match="frame_dt must be a positive"):
        read_four_column(f, frame_dt=0.0)


def test_obsmat_uses_columns_3_and_5_and_step_6(tmp_path):
    f = tmp_path / "obsmat.txt"
    rows = [
        (780, 1, 8.0, 0.0, 3.0, 1.5, 0.0, 0.2),
        (786, 1, 8.6, 0.0, 3.2, 1.5, 0.0, 0.5),
        (792, 1, 9.2, 0.0, 3.4, 1.5, 0.0, 0.5),
        (786, 2, -1.0, 0.0, -2.0, 0.0, 0.0, 0.0),
        (798, 2, -1.0, 0.0, -1.0, 0.0, 0.0, 0.0),
    ]
    f.write_text("".join("   ".join(f"{v:.7e}" for v in r) + "\n" for r in rows))
    tracks = read_obsmat(f, scene="eth")
    assert [(tr.ped_id, len(tr)) for tr in tracks] == [(1, 3), (2, 1), (2, 1)]  # ped 2 has a gap
    np.testing.assert_allclose(tracks[0].t, [52.0, 52.4, 52.8])
    np.testing.assert_allclose(tracks[0].xy, [[8.0, 3.0], [8.6, 3.2], [9.2, 3.4]])
    speeds = step_speeds(tracks)
    np.testing.assert_allclose(speeds, np.hypot(0.6, 0.2) / 0.4)
    f.write_text("780 1 8.0 0.0 3.0\n")
    with pytest.raises(DataError, match=r"obsmat\.txt:1: expected 8 numeric columns, got 5"):
        read_obsmat(f)


# ----------------------------------------------------------------------------------------------
# Scene registry, splits, data root
# ----------------------------------------------------------------------------------------------


def test_scene_registry_time_bases():
    assert set(TRAIN_SCENES + EXTRA_TRAIN_SCENES + EVAL_SCENES) == set(SCENES)
    (eth,) = SCENES["eth"].files
    assert eth.relpath == "raw/eth/seq_eth/obsmat.txt" and eth.kind == "obsmat"
    assert (eth.frame_step, eth.frame_dt) == (6, 0.4)
    for name in ("hotel", "zara1", "zara2", "univ", "zara3", "uni_examples"):
        for src in SCENES[name].files:
            assert (src.kind, src.frame_step, src.frame_dt) == ("four_column", 10, 0.4)
            assert "biwi_eth" not in src.relpath
    assert [s.scene for s in SCENES["univ"].files] == ["univ/students001", "univ/students003"]


def _fake_root(tmp_path: Path) -> Path:
    """A data root with a tiny hotel (4-column) and a two-file univ."""
    root = tmp_path / "eth_ucy"
    (root / "hotel").mkdir(parents=True)
    (root / "univ").mkdir()
    # hotel: ped 1 walks from t=0 to t=4 s (frames 0..100); ped 2 only late.
    _write(root / "hotel" / "biwi_hotel.txt", [(10 * k, 1, 0.1 * k, 0.0) for k in range(11)] + [(90, 2, 5, 5), (100, 2, 5, 6)])
    _write(root / "univ" / "students001.txt", [(0, 1, 0, 0), (10, 1, 1, 0), (0, 4, 2, 2), (10, 4, 2, 3)])
    _write(root / "univ" / "students003.txt", [(0, 1, 9, 9), (10, 1, 9, 8)])
    return root


def test_load_scene_train_val_split_by_time(tmp_path):
    root = _fake_root(tmp_path)
    full = load_scene(root, "hotel")
    train = load_scene(root, "hotel", "train")
    val = load_scene(root, "hotel", "val")
    boundary = 0.8 * 4.0
    assert max(tr.t[-1] for tr in train) < boundary <= min(tr.t[0] for tr in val)
    assert sum(len(tr) for tr in train) + sum(len(tr) for tr in val) == sum(len(tr) for tr in full)
    # ped 1 crosses the boundary and is cut; ped 2 is only in val
    assert [tr.ped_id for tr in train] == [1]
    assert sorted(tr.ped_id for tr in val) == [1, 2]


def test_load_scene_univ_unique_ids_and_names(tmp_path):
    tracks = load_scene(_fake_root(tmp_path), "univ")
    keys = [(tr.scene, tr.ped_id) for tr in tracks]
    assert len({tr.ped_id for tr in tracks}) == 3
    assert {tr.scene for tr in tracks} == {"univ/students001", "univ/students003"}
    assert ("univ/students003", 6) in keys  # id 1 + offset 5 (= max id of the first file + 1)


def test_load_scene_errors(tmp_path):
    root = _fake_root(tmp_path)
    with pytest.raises(DataError, match=r"unknown scene 'nope'.*'eth'.*'zara2'"):
        load_scene(root, "nope")
    with pytest.raises(DataError, match=r"split must be one of"):
        load_scene(root, "hotel", "test")
    with pytest.raises(DataError, match=r"missing_root: data root folder not found"):
        load_scene(tmp_path / "missing_root", "hotel")
    with pytest.raises(DataError, match=r"crowds_zara01\.txt.*not found"):
        load_scene(root, "zara1")


def test_find_data_root_order(tmp_path, monkeypatch):
    explicit = tmp_path / "explicit"
    explicit.mkdir()
    envdir = tmp_path / "env"
    envdir.mkdir()
    monkeypatch.setenv("MRRD_DATA", str(envdir))
    assert find_data_root(explicit) == explicit
    assert find_data_root() == envdir
    with pytest.raises(DataError, match=r"nowhere: data folder not found"):
        find_data_root(tmp_path / "nowhere")
    monkeypatch.setenv("MRRD_DATA", str(tmp_path / "badenv"))
    with pytest.raises(DataError, match=r"badenv.*MRRD_DATA"):
        find_data_root()
    monkeypatch.delenv("MRRD_DATA")
    default = eth_ucy.default_data_root()
    assert default == Path(eth_ucy.__file__).resolve().parents[2].parent / "shared" / "data" / "eth_ucy"
    assert find_data_root() == (default if default.is_dir() else None)


# ----------------------------------------------------------------------------------------------
# Resampling
# ----------------------------------------------------------------------------------------------


def _track(t, xy) -> Track:
    return Track(scene="s", ped_id=0, t=np.asarray(t, float), xy=np.asarray(xy, float))


def test_resample_grid_endpoints_and_no_extrapolation():
    t = np.array([10.0, 10.4, 10.8, 11.2])
    xy = np.array([[0.0, 0.0], [0.5, 0.1], [0.8, 0.6], [1.0, 1.2]])
    out = resample_track(_track(t, xy), dt=0.1)
    assert out.t.shape == (13,) and out.xy.shape == (13, 2)
    np.testing.assert_allclose(np.diff(out.t), 0.1, atol=1e-9)
    assert out.t[0] == t[0] and out.t[-1] == t[-1]
    np.testing.assert_allclose(out.xy[0], xy[0], atol=1e-12)
    np.testing.assert_allclose(out.xy[-1], xy[-1], atol=1e-12)
    np.testing.assert_allclose(out.xy[::4], xy, atol=1e-9)  # passes through every sample
    # span not a multiple of dt: grid stops before the last sample
    out = resample_track(_track([0.0, 0.4, 0.75], [[0, 0], [1, 0], [2, 0]]), dt=0.1)
    np.testing.assert_allclose(out.t, np.arange(8) * 0.1, atol=1e-12)
    assert out.t[-1] <= 0.75


def test_resample_defaults_to_the_planner_time_step():
    # the public default grid is the planner's dt (WorldConfig.dt = 0.1 s), not another spacing
    import inspect

    from mrrd_jax.config import WorldConfig

    for fn in (resample_track, resample_tracks):
        assert inspect.signature(fn).parameters["dt"].default == WorldConfig().dt
    out = resample_track(_track([0.0, 0.5, 1.0], [[0, 0], [0.5, 0], [1, 0]]))
    np.testing.assert_allclose(np.diff(out.t), WorldConfig().dt, atol=1e-9)


def test_resample_constant_speed_line_exact():
    t = np.arange(6) * 0.4
    v = np.array([1.2, -0.5])
    out = resample_track(_track(t, 3.0 + t[:, None] * v), dt=0.1)
    np.testing.assert_allclose(out.xy, 3.0 + out.t[:, None] * v, atol=1e-12)
    speeds = np.linalg.norm(np.diff(out.xy, axis=0), axis=-1) / 0.1
    np.testing.assert_allclose(speeds, np.linalg.norm(v), atol=1e-9)


def test_resample_is_c1_smooth():
    t = np.arange(5) * 0.4
    xy = np.stack([t, np.sin(2 * t)], axis=-1)
    out = resample_track(_track(t, xy), dt=0.01)
    vel = np.diff(out.xy, axis=0) / 0.01
    # smooth parts change velocity by ~0.05 m/s per 0.01 s step; piecewise-linear interpolation
    # would jump by ~0.8 m/s at the knots
    assert np.max(np.abs(np.diff(vel, axis=0))) < 0.1


def test_resample_errors_and_dropping():
    with pytest.raises(DataError, match="at least 2 points"):
        resample_track(_track([0.0], [[0, 0]]))
    with pytest.raises(DataError, match="strictly increasing"):
        resample_track(_track([0.0, 0.0], [[0, 0], [1, 1]]))
    with pytest.raises(DataError, match="dt must be a positive"):
        resample_track(_track([0.0, 0.4], [[0, 0], [1, 1]]), dt=-0.1)
    tracks = [_track([0.0], [[0, 0]]), _track([0.0, 0.4], [[0, 0], [1, 0]]), _track(np.arange(5) * 0.4, np.zeros((5, 2)))]
    assert [len(tr) for tr in resample_tracks(tracks, 0.1)] == [5, 17]
    assert [len(tr) for tr in resample_tracks(tracks, 0.1, min_duration_s=1.0)] == [17]


# ----------------------------------------------------------------------------------------------
# Synthetic walks
# ----------------------------------------------------------------------------------------------


def test_synthetic_shapes_speeds_and_determinism():
    walks = synthetic_tracks(24, length=300, dt=0.1, seed=3)
    assert len(walks) == 24 and all(w.shape == (300, 2) for w in walks)
    arr = np.stack(walks)
    assert np.all(np.isfinite(arr))
    speeds = np.linalg.norm(np.diff(arr, axis=1), axis=-1) / 0.1
    assert 1.0 <= np.median(speeds) <= 1.5
    assert speeds.max() <= 1.8
    accel = np.abs(np.diff(speeds, axis=1)) / 0.1
    assert accel.max() <= 1.0 + 1e-9
    again = np.stack(synthetic_tracks(24, length=300, dt=0.1, seed=3))
    np.testing.assert_array_equal(arr, again)
    assert not np.allclose(arr, np.stack(synthetic_tracks(24, length=300, dt=0.1, seed=4)))


def test_synthetic_turns_smoothly_and_goes_somewhere():
    arr = np.stack(synthetic_tracks(16, length=400, dt=0.1, seed=0))
    step = np.diff(arr, axis=1)
    moving = np.linalg.norm(step, axis=-1) > 0.05  # > 0.5 m/s
    heading = np.arctan2(step[..., 1], step[..., 0])
    turn = np.abs((np.diff(heading, axis=1) + np.pi) % (2 * np.pi) - np.pi)
    both = moving[:, 1:] & moving[:, :-1]
    assert np.max(turn[both]) < 0.25  # rad per 0.1 s step
    assert np.median(np.linalg.norm(arr[:, -1] - arr[:, 0], axis=-1)) > 10.0  # 40 s of walking


def test_synthetic_rejects_bad_args():
    with pytest.raises(DataError, match="n must be a positive integer"):
        synthetic_tracks(0)
    with pytest.raises(DataError, match="length must be an integer >= 2"):
        synthetic_tracks(2, length=1)


# ----------------------------------------------------------------------------------------------
# Track bank and windows
# ----------------------------------------------------------------------------------------------


def _line_tracks():
    """Three tracks with known points: track i, waypoint k at (k, 100 i) m."""
    lengths = [40, 12, 25]
    return [np.stack([np.arange(n, dtype=float), np.full(n, 100.0 * i)], axis=-1) for i, n in enumerate(lengths)]


def test_build_bank_pairs_padding_and_stride():
    bank = build_bank(_line_tracks(), horizon=8)
    assert bank.tracks.dtype == jnp.float32 and bank.lengths.dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(bank.lengths), [40, 12, 25])
    assert bank.tracks.shape == (3, 40, 2)
    np.testing.assert_array_equal(np.asarray(bank.tracks[1, 12:]), np.tile([11.0, 100.0], (28, 1)))
    tr, st = np.asarray(bank.pair_track), np.asarray(bank.pair_start)
    assert bank.num_pairs == (40 - 8) + (12 - 8) + (25 - 8)
    assert np.all(np.asarray(bank.lengths)[tr] - st > 8)
    np.testing.assert_array_equal(st[tr == 1], [0, 1, 2, 3])
    strided = build_bank(_line_tracks(), horizon=8, start_stride=3)
    np.testing.assert_array_equal(np.asarray(strided.pair_start)[np.asarray(strided.pair_track) == 0], np.arange(0, 32, 3))


def test_build_bank_drops_short_tracks_and_errors():
    bank = build_bank(_line_tracks(), horizon=20)
    np.testing.assert_array_equal(np.asarray(bank.lengths), [40, 25])
    with pytest.raises(DataError, match=r"3 track\(s\), longest has 40 waypoints \(need > 40\)"):
        build_bank(_line_tracks(), horizon=40)
    with pytest.raises(DataError, match=r"tracks\[1\]: expected shape \(L, 2\)"):
        build_bank([np.zeros((50, 2)), np.zeros((50, 3))], horizon=8)
    with pytest.raises(DataError, match=r"tracks\[0\]: contains NaN"):
        build_bank([np.full((50, 2), np.nan)], horizon=8)
    cut = build_bank(_line_tracks(), horizon=8, max_len=20)
    np.testing.assert_array_equal(np.asarray(cut.lengths), [20, 20, 12, 20])  # 40 -> 20+20, 25 -> 20+5(dropped)


def test_sample_windows_geometry_zero_rotation():
    tracks = _line_tracks()
    bank = build_bank(tracks, horizon=8)
    w = sample_windows(jax.random.key(0), bank, batch=512, horizon=8, u_max=30, max_turn=0.0)
    assert w.paths.shape == (512, 8, 2) and w.goals.shape == (512, 2) and w.urgency.shape == (512,)
    assert w.urgency.dtype == jnp.int32
    paths, goals, u = np.asarray(w.paths), np.asarray(w.goals), np.asarray(w.urgency)
    np.testing.assert_array_equal(paths[:, 0], 0.0)
    # on these tracks waypoint k - start is (k - start, 0): path = (0..7, 0), goal = (u, 0)
    np.testing.assert_allclose(paths, np.broadcast_to(np.stack([np.arange(8.0), np.zeros(8)], -1), paths.shape), atol=1e-5)
    np.testing.assert_allclose(goals, np.stack([u, np.zeros_like(u)], -1), atol=1e-5)
    # urgency in [H, u_max); the exact per-window bound min(u_max, R) is checked below
    assert u.min() >= 8 and u.max() < 30
    assert np.any(u >= 25)  # long track reaches high urgencies


def test_sample_windows_goal_is_waypoint_u_of_its_track():
    rng = np.random.default_rng(0)
    tracks = [np.cumsum(rng.normal(size=(n, 2)), axis=0) for n in (60, 45, 33)]
    bank = build_bank(tracks, horizon=8)
    key = jax.random.key(7)
    w = sample_windows(key, bank, batch=256, horizon=8, u_max=50, max_turn=0.0)
    # recompute the sampled pairs with the same subkeys
    key_pair, _, _ = jax.random.split(key, 3)
    pair = np.asarray(jax.random.randint(key_pair, (256,), 0, bank.num_pairs))
    tr, st = np.asarray(bank.pair_track)[pair], np.asarray(bank.pair_start)[pair]
    u = np.asarray(w.urgency)
    remaining = np.asarray(bank.lengths)[tr] - st
    assert np.all(u >= 8) and np.all(u < np.minimum(50, remaining))
    for b in range(256):
        src = tracks[tr[b]]
        np.testing.assert_allclose(np.asarray(w.paths[b]), src[st[b] : st[b] + 8] - src[st[b]], atol=1e-4)
        np.testing.assert_allclose(np.asarray(w.goals[b]), src[st[b] + u[b]] - src[st[b]], atol=1e-4)


def test_sample_windows_rotation_preserves_speeds_and_goal_distance():
    tracks = synthetic_tracks(8, length=120, dt=0.1, seed=1)
    bank = build_bank(tracks, horizon=32)
    key = jax.random.key(3)
    flat = sample_windows(key, bank, batch=128, horizon=32, u_max=100, max_turn=0.0)
    turned = sample_windows(key, bank, batch=128, horizon=32, u_max=100, max_turn=np.pi)
    np.testing.assert_array_equal(np.asarray(flat.urgency), np.asarray(turned.urgency))
    step = lambda p: np.linalg.norm(np.diff(np.asarray(p), axis=1), axis=-1)
    np.testing.assert_allclose(step(turned.paths), step(flat.paths), atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(turned.goals, axis=-1), np.linalg.norm(flat.goals, axis=-1), atol=1e-4)
    assert not np.allclose(np.asarray(turned.goals), np.asarray(flat.goals), atol=1e-2)
    np.testing.assert_array_equal(np.asarray(turned.paths[:, 0]), 0.0)


def test_sample_windows_jit_and_determinism():
    bank = build_bank(synthetic_tracks(4, length=80, seed=0), horizon=16)
    fn = jax.jit(sample_windows, static_argnames=("batch", "horizon", "u_max"))
    a = fn(jax.random.key(5), bank, batch=32, horizon=16, u_max=60, max_turn=1.0)
    b = fn(jax.random.key(5), bank, batch=32, horizon=16, u_max=60, max_turn=1.0)
    c = fn(jax.random.key(6), bank, batch=32, horizon=16, u_max=60, max_turn=1.0)
    eager = sample_windows(jax.random.key(5), bank, batch=32, horizon=16, u_max=60, max_turn=1.0)
    for x, y, z in zip(a, b, eager):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        np.testing.assert_allclose(np.asarray(x), np.asarray(z), atol=1e-5)
    assert not np.array_equal(np.asarray(a.paths), np.asarray(c.paths))
    assert all(np.all(np.isfinite(np.asarray(x))) for x in a)


def test_sample_windows_argument_checks():
    bank = build_bank(_line_tracks(), horizon=8)
    with pytest.raises(DataError, match="exceeds the horizon the bank was built for"):
        sample_windows(jax.random.key(0), bank, batch=4, horizon=16)
    with pytest.raises(DataError, match=r"u_max \(8\) must exceed horizon \(8\)"):
        sample_windows(jax.random.key(0), bank, batch=4, horizon=8, u_max=8)


def test_urgency_reach_counts_hand_computed():
    bank = build_bank(_line_tracks(), horizon=8)  # lengths 40, 12, 25
    counts = urgency_reach_counts(bank, horizon=8, u_max=30)
    assert counts.shape == (30,)
    assert np.all(counts[:8] == 0)
    # starts s allow u iff L - s > u: per track max(0, L - u) starts (s in [0, L-8) and s < L-u)
    expected = [sum(max(0, n - u) for n in (40, 12, 25)) for u in range(8, 30)]
    np.testing.assert_array_equal(counts[8:], expected)
    assert counts[8] == bank.num_pairs


# ----------------------------------------------------------------------------------------------
# Real data (skipped without ../shared)
# ----------------------------------------------------------------------------------------------


def test_real_median_speeds_at_physical_time_base():
    root = _real_data_root()
    eth = np.median(step_speeds(load_scene(root, "eth")))
    hotel = np.median(step_speeds(load_scene(root, "hotel")))
    assert 1.0 <= eth <= 1.6, f"ETH median speed {eth:.2f} m/s: wrong time base?"
    assert 1.0 <= hotel <= 1.5
    # the stretched biwi_eth.txt read at 0.4 s per step would be ~2.45 m/s
    stretched = np.median(step_speeds(read_four_column(root / "eth" / "biwi_eth.txt", 0.4)))
    assert stretched > 2.0


@pytest.mark.parametrize("name", sorted(SCENES))
def test_real_scenes_load_with_disjoint_splits(name):
    root = _real_data_root()
    full = load_scene(root, name)
    train, val = load_scene(root, name, "train"), load_scene(root, name, "val")
    assert full and train and val
    for scene in {tr.scene for tr in full}:
        tr_end = max(tr.t[-1] for tr in train if tr.scene == scene)
        va_start = min(tr.t[0] for tr in val if tr.scene == scene)
        assert tr_end < va_start
    assert sum(map(len, train)) + sum(map(len, val)) == sum(map(len, full))
    assert len({(tr.scene, tr.ped_id, tr.t[0]) for tr in full}) == len(full)
    for tr in full:
        assert np.all(np.isfinite(tr.xy)) and np.all(np.diff(tr.t) > 0)


def test_real_report_json(capsys):
    root = _real_data_root()
    rep = data_report(root, ["eth", "hotel"], splits=("train",))
    assert rep["scenes"]["eth"]["n_tracks"] == 360
    assert 1.3 < rep["scenes"]["eth"]["median_speed_mps"] < 1.6
    reach = rep["reach"]["train"]["eth+hotel"]["reach_counts"]
    assert reach["32"] >= reach["50"] >= reach["199"] > 0
    assert report_main(["--data", str(root), "--scenes", "hotel"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenes"]["hotel"]["n_tracks"] == 389


def test_report_cli_errors(tmp_path, capsys):
    assert report_main(["--data", str(tmp_path / "missing")]) == 2
    assert "data folder not found" in capsys.readouterr().err
