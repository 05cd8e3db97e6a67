"""Tests for mrrd_jax.viz: figures, GIF animation and the planning-time histogram (tiny inputs)."""

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.patches import Circle
from PIL import Image

from mrrd_jax.validation import InputError
from mrrd_jax.viz import animate_trial, figure_axes, planning_time_histogram, plot_segments, plot_trial
from mrrd_jax.world.maps import get_map, make_map

T = 9  # positions per robot


def _tiny_trial():
    """2 real robots + 1 masked slot, 2 humans (one leaves half-way)."""
    t = np.arange(T)[:, None] * 0.1
    positions = np.stack([
        np.array([-5.0, 0.0]) + t * np.array([2.0, 0.0]),
        np.array([5.0, 1.0]) + t * np.array([-2.0, 0.5]),
        np.zeros((T, 2)),
    ]).astype(np.float32)
    goals = np.array([[5.0, 0.0], [-5.0, 3.0], [0.0, 0.0]], np.float32)
    robot_mask = np.array([True, True, False])
    humans = np.stack([np.array([0.0, -3.0]) + t * np.array([0.0, 1.0]), np.tile([2.0, 2.0], (T, 1))])
    present = np.ones((2, T), bool)
    present[1, T // 2:] = False
    return positions, goals, robot_mask, humans.astype(np.float32), present


def test_plot_trial_returns_figure_with_true_radii():
    world_map = make_map(circles=[[0.0, 5.0, 1.0]], boxes=[[-3.0, -3.0, 1.0, 0.5]])
    fig = plot_trial(None, *_tiny_trial(), world_map, step=4)
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    radii = sorted(round(p.get_radius(), 3) for p in ax.patches if isinstance(p, Circle))
    # 1 obstacle (r 1.0), 2 robots (0.15; the masked slot is not drawn), 2 humans (0.3)
    assert radii == [0.15, 0.15, 0.3, 0.3, 1.0]
    assert ax.get_title() == "t = 0.4 s"
    robot_centres = sorted(tuple(np.round(p.center, 3)) for p in ax.patches
                           if isinstance(p, Circle) and round(p.get_radius(), 3) == 0.15)
    assert robot_centres == [(-4.2, 0.0), (4.2, 1.2)]


def test_plot_trial_hides_absent_humans_and_draws_into_given_axes():
    fig0, ax = figure_axes()
    fig = plot_trial(ax, *_tiny_trial(), get_map("empty"))  # last step: human 1 has left
    assert fig is fig0
    humans = [p for p in ax.patches if isinstance(p, Circle) and round(p.get_radius(), 3) == 0.3]
    assert sorted(p.get_visible() for p in humans) == [False, True]
    with pytest.raises(InputError, match="step"):
        plot_trial(None, *_tiny_trial(), get_map("empty"), step=T)


def test_animate_trial_writes_multi_frame_gif(tmp_path):
    out = animate_trial(tmp_path / "sub" / "trial.gif", *_tiny_trial(), get_map("spheres"), every=2, dpi=40,
                        figsize=(3, 3))
    assert out.exists()
    with Image.open(out) as im:
        assert im.format == "GIF"
        assert im.n_frames == 5  # steps 0, 2, 4, 6, 8
    with pytest.raises(InputError, match="gif"):
        animate_trial(tmp_path / "trial.png", *_tiny_trial(), get_map("empty"))
    with pytest.raises(InputError, match="every"):
        animate_trial(tmp_path / "t.gif", *_tiny_trial(), get_map("empty"), every=0)


def test_plot_segments_returns_figure():
    h = 6
    positions = np.array([[0.0, 0.0], [1.0, 1.0]], np.float32)
    goals = np.array([[3.0, 0.0], [1.0, 4.0]], np.float32)
    steps = np.linspace(0.0, 1.0, h)[:, None]
    paths = np.stack([positions[0] + steps * [1.0, 0.0], positions[1] + steps * [0.0, 1.0]])
    humans = np.stack([np.array([-2.0, 0.0]) + steps * [0.5, 0.0]])
    fig = plot_segments(positions, goals, paths, humans, np.ones((1, h), bool), get_map("simple"))
    assert isinstance(fig, Figure) and "2 robots" in fig.axes[0].get_title()
    with pytest.raises(InputError, match="paths"):
        plot_segments(positions, goals, paths[:1], humans, np.ones((1, h), bool), get_map("simple"))


def test_planning_time_histogram_writes_png(tmp_path):
    times = {"6 robots": [0.5, 0.6, np.nan, 1.9], "15 robots": np.array([0.7, 1.2, 2.5]), "none": [np.nan]}
    out = planning_time_histogram(times, tmp_path / "hist.png", budget=1.6)
    with Image.open(out) as im:
        assert im.format == "PNG" and im.size[0] > im.size[1]
    with pytest.raises(InputError, match="non-empty"):
        planning_time_histogram({}, tmp_path / "h.png")
    with pytest.raises(InputError, match="finite"):
        planning_time_histogram({"a": [-1.0]}, tmp_path / "h.png")


def test_trial_end_is_the_last_arrival_or_the_time_cap():
    from mrrd_jax.viz import trial_end

    mask = np.array([True, True, False])
    assert trial_end(np.array([40, 123, -1]), mask, 177) == (123, "all 2 robots arrived: t = 12.3 s")
    assert trial_end(np.array([40, -1, -1]), mask, 177) == (176, "time cap t = 17.6 s: 1 of 2 robots arrived")
    with pytest.raises(InputError, match="robot_mask"):
        trial_end(np.array([1, 2, 3]), np.zeros(3, bool), 177)


def test_plot_trial_takes_a_title():
    fig = plot_trial(None, *_tiny_trial(), get_map("empty"), step=6, title="all 2 robots arrived: t = 0.6 s")
    assert fig.axes[0].get_title() == "all 2 robots arrived: t = 0.6 s"
