"""The generic guided denoiser (mrrd_jax.denoiser): pins, guidance from a cost, smoothers.

A stand-in eps model (predicts zero noise) keeps every check hand-checkable and independent of
trained weights; both planners (the MRRD sampler and the CoBL-style baseline) run these pieces.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mrrd_jax.baselines.cobl import CoblConfig
from mrrd_jax.config import DiffusionConfig, SamplerConfig
from mrrd_jax.denoiser import (
    GuidanceSettings,
    denoise,
    end_pinned_matrix,
    end_pinned_smoother,
    guided_sample,
    make_guidance,
    movable_mask,
    pinned_smoother,
    smooth_paths,
    smoothing_matrices,
)
from mrrd_jax.diffusion import make_schedule

H = 12
SCHED = make_schedule(DiffusionConfig(steps=10), 5)


def zero_eps(x, t, goal, urgency, n_pins):
    return jnp.zeros_like(x)


def _inputs(b=3, n_pins=2):
    keys = jax.random.split(jax.random.PRNGKey(0), b)
    pins = jnp.stack([jnp.zeros((b, 2)), jnp.full((b, 2), 0.05)], axis=1)
    return dict(keys=keys, pins=pins, n_pins=jnp.full((b,), n_pins, jnp.int32), goal=jnp.zeros((b, 2)),
                urgency=jnp.full((b,), 40, jnp.int32))


def test_denoise_keeps_leading_pins_and_optional_end_pin():
    a = _inputs()
    x = denoise(zero_eps, SCHED, a["keys"], a["pins"], a["n_pins"], a["goal"], a["urgency"], H)
    np.testing.assert_array_equal(np.asarray(x[:, :2]), np.asarray(a["pins"]))
    end = jnp.asarray([[1.0, 2.0]] * 3)
    y = denoise(zero_eps, SCHED, a["keys"], a["pins"], a["n_pins"], a["goal"], a["urgency"], H, end_pin=end)
    np.testing.assert_array_equal(np.asarray(y[:, -1]), np.asarray(end))
    # rows are independent: a row's sample depends only on its own key
    one = denoise(zero_eps, SCHED, a["keys"][1:2], a["pins"][1:2], a["n_pins"][1:2], a["goal"][1:2], a["urgency"][1:2], H)
    np.testing.assert_allclose(np.asarray(one[0]), np.asarray(x[1]), atol=1e-6)


def test_denoise_ddim_keeps_pins_is_row_independent_and_refuses_unknown_solvers():
    a = _inputs()
    args = (zero_eps, SCHED, a["keys"], a["pins"], a["n_pins"], a["goal"], a["urgency"], H)
    x = denoise(*args, solver="ddim")
    np.testing.assert_array_equal(np.asarray(x[:, :2]), np.asarray(a["pins"]))
    assert not np.allclose(np.asarray(x), np.asarray(denoise(*args)))  # another update than DDPM's
    one = denoise(zero_eps, SCHED, a["keys"][1:2], a["pins"][1:2], a["n_pins"][1:2], a["goal"][1:2],
                  a["urgency"][1:2], H, solver="ddim")
    np.testing.assert_allclose(np.asarray(one[0]), np.asarray(x[1]), atol=1e-6)
    with pytest.raises(ValueError, match="solver"):
        denoise(*args, solver="euler")


def test_guidance_moves_down_the_cost_and_only_movable_waypoints():
    target = jnp.asarray([0.5, -0.5])

    def cost(x):  # sum of squared distances of every waypoint to a target point (normalised units)
        return jnp.sum((x - target) ** 2)

    grad_fn = jax.vmap(jax.grad(cost))
    settings = GuidanceSettings(guidance_step=0.05, guidance_inner_steps=2, guide_fraction=0.4, final_guidance_steps=3)
    scale = 2.0
    movable = movable_mask(H, 2)
    guide, finish = make_guidance(grad_fn, movable, scale, SCHED, settings)
    x = jax.random.normal(jax.random.PRNGKey(1), (3, H, 2))
    # guided only in the last ceil(0.4 * 5) = 2 sampling steps (k = 0, 1)
    assert float(jnp.abs(guide(x, jnp.asarray(4))).max()) == 0.0
    shift = guide(x, jnp.asarray(1))
    np.testing.assert_array_equal(np.asarray(shift[:, :2]), 0.0)  # pinned waypoints never move
    # each inner step moves a waypoint by at most guidance_step metres = 0.05 / scale normalised units
    per_wp = np.linalg.norm(np.asarray(shift), axis=-1)
    assert per_wp.max() <= 2 * 0.05 / scale + 1e-6 and per_wp[:, 2:].min() > 0
    y = finish(x)
    assert float(jax.vmap(cost)(y).sum()) < float(jax.vmap(cost)(x).sum())
    np.testing.assert_array_equal(np.asarray(y[:, :2]), np.asarray(x[:, :2]))


def test_guided_sample_unguided_equals_denoise_and_smoother_applies():
    a = _inputs()
    plain = denoise(zero_eps, SCHED, a["keys"], a["pins"], a["n_pins"], a["goal"], a["urgency"], H)
    same = guided_sample(zero_eps, SCHED, a["keys"], pins=a["pins"], n_pins=a["n_pins"], goal=a["goal"],
                         urgency=a["urgency"], horizon=H)
    np.testing.assert_array_equal(np.asarray(plain), np.asarray(same))
    smooth = pinned_smoother(H, 2, 10.0)
    smoothed = guided_sample(zero_eps, SCHED, a["keys"], pins=a["pins"], n_pins=a["n_pins"], goal=a["goal"],
                             urgency=a["urgency"], horizon=H, smoother=smooth)
    np.testing.assert_array_equal(np.asarray(smoothed), np.asarray(smooth(plain)))


def test_guidance_settings_read_from_both_planner_configs():
    s = GuidanceSettings.of(SamplerConfig(guidance_step=0.3, scale_by_variance=True))
    assert (s.guidance_step, s.scale_by_variance) == (0.3, True)
    c = GuidanceSettings.of(CoblConfig(final_guidance_steps=7))
    assert (c.final_guidance_steps, c.scale_by_variance) == (7, False)  # CoblConfig has no variance scaling


def test_smoothing_keeps_pins_and_straight_lines():
    a, b = smoothing_matrices(32, 2, 10.0)
    line = jnp.asarray(np.stack([np.linspace(0, 3, 32), np.linspace(1, -2, 32)], -1)[None], jnp.float32)
    np.testing.assert_allclose(np.asarray(smooth_paths(line, a, b)), np.asarray(line), atol=1e-4)
    rng = np.random.default_rng(0)
    noisy = line + jnp.asarray(rng.normal(0, 0.01, line.shape), jnp.float32)
    out = np.asarray(smooth_paths(noisy, a, b))
    np.testing.assert_array_equal(out[:, :2], np.asarray(noisy)[:, :2])
    rough = lambda p: np.abs(np.diff(p, 2, axis=1)).mean()
    assert rough(out) < 0.3 * rough(np.asarray(noisy))


def test_end_pinned_smoother_keeps_ends_and_straight_lines():
    s = end_pinned_matrix(10, 10.0)
    line = np.stack([np.linspace(-2, 3, 10), np.linspace(1, -1, 10)], axis=-1).astype(np.float32)
    np.testing.assert_allclose(s @ line, line, atol=1e-5)
    wiggly = line + 0.1 * np.random.default_rng(0).normal(size=line.shape).astype(np.float32)
    out = s @ wiggly
    np.testing.assert_array_equal(out[[0, -1]], wiggly[[0, -1]])
    assert np.abs(np.diff(out, 2, axis=0)).mean() < np.abs(np.diff(wiggly, 2, axis=0)).mean()
    batched = np.asarray(end_pinned_smoother(10, 10.0)(jnp.asarray(wiggly[None])))[0]
    np.testing.assert_allclose(batched, out, atol=1e-6)


@pytest.mark.parametrize("start, end", [(1, False), (2, False), (1, True)])
def test_movable_mask(start, end):
    m = movable_mask(8, start, end)
    assert m.shape == (1, 8, 1)
    expected = np.ones(8, np.float32)
    expected[:start] = 0
    if end:
        expected[-1] = 0
    np.testing.assert_array_equal(m[0, :, 0], expected)
