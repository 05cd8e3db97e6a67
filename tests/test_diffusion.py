"""Tests of mrrd_jax.diffusion: schedules, respacing, pins, forward noising, loss, reverse step."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mrrd_jax.config import DiffusionConfig
from mrrd_jax.diffusion import (
    Schedule,
    apply_pins,
    diffusion_loss,
    make_schedule,
    predict_x0,
    q_sample,
    reverse_step,
    training_alphas_cumprod,
)

H = 8  # waypoints per test path


def _manual_schedule(alphas_cumprod) -> Schedule:
    """A schedule with given cumulative alphas (other coefficients consistent with them)."""
    ab = np.asarray(alphas_cumprod, np.float64)
    ab_prev = np.concatenate([[1.0], ab[:-1]])
    betas = 1.0 - ab / ab_prev
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        post_var = np.nan_to_num(betas * (1 - ab_prev) / (1 - ab))
        coef_x0 = np.nan_to_num(betas * np.sqrt(ab_prev) / (1 - ab))
        coef_xt = np.nan_to_num((1 - ab_prev) * np.sqrt(1 - betas) / (1 - ab))
    return Schedule(
        timesteps=jnp.arange(ab.shape[0], dtype=jnp.int32),
        alphas_cumprod=f32(ab),
        alphas_cumprod_prev=f32(ab_prev),
        betas=f32(betas),
        posterior_variance=f32(post_var),
        posterior_coef_x0=f32(coef_x0),
        posterior_coef_xt=f32(coef_xt),
    )


# ---------------------------------------------------------------------------------------
# schedules
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("schedule", ["cosine", "linear"])
@pytest.mark.parametrize("steps", [2, 10, 25, 100])
def test_schedule_is_monotone_and_in_unit_interval(schedule, steps):
    sched = make_schedule(DiffusionConfig(steps=steps, schedule=schedule))
    ab = np.asarray(sched.alphas_cumprod)
    assert ab.shape == (steps,)
    assert np.all(ab > 0) and np.all(ab < 1)
    assert np.all(np.diff(ab) < 0), "alphas_cumprod must strictly decrease"
    betas = np.asarray(sched.betas)
    assert np.all(betas > 0) and np.all(betas < 1)
    var = np.asarray(sched.posterior_variance)
    assert np.all(var >= 0) and np.all(np.isfinite(var))
    assert var[0] == 0.0  # the last reverse step is noise-free by construction
    np.testing.assert_array_equal(np.asarray(sched.timesteps), np.arange(steps))
    np.testing.assert_allclose(np.asarray(sched.alphas_cumprod_prev), np.concatenate([[1.0], ab[:-1]]), rtol=1e-6)


def test_linear_schedule_matches_hand_computation():
    cfg = DiffusionConfig(steps=3, schedule="linear", beta_start=0.1, beta_end=0.3)
    np.testing.assert_allclose(training_alphas_cumprod(cfg), [0.9, 0.9 * 0.8, 0.9 * 0.8 * 0.7], rtol=1e-12)


def test_cosine_schedule_first_beta_is_small_and_last_step_is_almost_pure_noise():
    ab = training_alphas_cumprod(DiffusionConfig(steps=25, schedule="cosine"))
    assert 1 - ab[0] < 0.01
    assert ab[-1] < 1e-3


def test_posterior_coefficients_at_step_zero_return_x0():
    # with alphas_cumprod_prev = 1 at k = 0 the posterior mean is exactly the predicted x0
    sched = make_schedule(DiffusionConfig(steps=25))
    np.testing.assert_allclose(float(sched.posterior_coef_x0[0]), 1.0, rtol=1e-6)
    np.testing.assert_allclose(float(sched.posterior_coef_xt[0]), 0.0, atol=1e-7)


@pytest.mark.parametrize("bad", [{"schedule": "quadratic"}, {"steps": 1}])
def test_bad_schedule_config_raises(bad):
    field = "schedule" if "schedule" in bad else "steps"
    with pytest.raises(ValueError, match=f"diffusion.{field}"):
        make_schedule(DiffusionConfig(**bad))


# ---------------------------------------------------------------------------------------
# respacing
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("schedule", ["cosine", "linear"])
@pytest.mark.parametrize("kept", [2, 3, 10, 24, 25])
def test_respacing_keeps_first_and_last_step_and_k_steps(schedule, kept):
    cfg = DiffusionConfig(steps=25, schedule=schedule)
    full = make_schedule(cfg)
    sched = make_schedule(cfg, kept)
    ts = np.asarray(sched.timesteps)
    assert sched.num_steps == kept == ts.shape[0]
    assert ts[0] == 0 and ts[-1] == 24
    assert np.all(np.diff(ts) > 0)
    # kept cumulative alphas are exactly those of the training chain at the kept steps
    np.testing.assert_array_equal(np.asarray(sched.alphas_cumprod), np.asarray(full.alphas_cumprod)[ts])
    ab, ab_prev, betas = (np.asarray(a, np.float64) for a in (sched.alphas_cumprod, sched.alphas_cumprod_prev, sched.betas))
    np.testing.assert_allclose(betas, 1 - ab / ab_prev, rtol=1e-6, atol=1e-7)  # beta_k of the kept chain
    np.testing.assert_allclose(ab_prev[1:], ab[:-1], rtol=1e-7)
    assert np.all(betas > 0) and np.all(betas < 1)


def test_respacing_to_one_step_keeps_the_noisiest_step():
    # a single sampling step must start from pure noise (the last training step) and land on x0
    sched = make_schedule(DiffusionConfig(steps=25), 1)
    assert sched.num_steps == 1
    assert int(sched.timesteps[0]) == 24
    np.testing.assert_allclose(float(sched.posterior_coef_x0[0]), 1.0, rtol=1e-6)


def test_respacing_out_of_range_raises():
    for bad in (0, 26):
        with pytest.raises(ValueError, match=r"sample_steps must be in \[1, 25\]"):
            make_schedule(DiffusionConfig(steps=25), bad)


# ---------------------------------------------------------------------------------------
# pins and forward noising
# ---------------------------------------------------------------------------------------


def test_apply_pins_sets_pinned_waypoints_exactly_and_respects_n_pins():
    x = jax.random.normal(jax.random.PRNGKey(0), (3, H, 2))
    pins = jnp.array([[[0.125, -3.5], [1e-7, 2.0]], [[7.0, 7.0], [-1.0, 0.3]], [[0.0, 0.0], [0.5, 0.5]]])
    n_pins = jnp.array([1, 2, 2], jnp.int32)
    out = np.asarray(apply_pins(x, pins, n_pins))
    x, pins = np.asarray(x), np.asarray(pins)
    for b, n in enumerate([1, 2, 2]):
        np.testing.assert_array_equal(out[b, :n], pins[b, :n])  # exact, not approximate
        np.testing.assert_array_equal(out[b, n:], x[b, n:])  # the rest untouched


def test_apply_pins_without_n_pins_pins_all():
    x = jnp.ones((2, H, 2))
    pins = jnp.full((2, 2, 2), -4.0)
    out = np.asarray(apply_pins(x, pins))
    np.testing.assert_array_equal(out[:, :2], -4.0)
    np.testing.assert_array_equal(out[:, 2:], 1.0)


def test_apply_pins_broadcasts_over_extra_leading_axes():
    x = jnp.zeros((2, 3, H, 2))  # (robots, samples, H, 2)
    pins = jnp.ones((2, 3, 2, 2))
    n_pins = jnp.array([[1, 2, 1], [2, 2, 1]], jnp.int32)
    out = np.asarray(apply_pins(x, pins, n_pins))
    np.testing.assert_array_equal(out[..., 1, 0], np.asarray(n_pins) == 2)
    np.testing.assert_array_equal(out[..., 0, :], 1.0)
    np.testing.assert_array_equal(out[..., 2:, :], 0.0)


def test_q_sample_with_unit_alpha_returns_x0_exactly():
    sched = _manual_schedule([1.0, 0.25])
    x0 = jax.random.normal(jax.random.PRNGKey(1), (3, H, 2))
    noise = jax.random.normal(jax.random.PRNGKey(2), (3, H, 2))
    np.testing.assert_array_equal(np.asarray(q_sample(x0, jnp.zeros(3, jnp.int32), noise, sched)), np.asarray(x0))
    # alphas_cumprod = 0.25: 0.5 * x0 + sqrt(0.75) * noise
    mixed = q_sample(x0, jnp.ones(3, jnp.int32), noise, sched)
    np.testing.assert_allclose(np.asarray(mixed), 0.5 * np.asarray(x0) + np.sqrt(0.75) * np.asarray(noise), rtol=1e-6, atol=1e-6)


def test_q_sample_uses_each_rows_own_step():
    sched = make_schedule(DiffusionConfig(steps=10))
    x0 = jnp.ones((2, H, 2))
    noise = jnp.zeros((2, H, 2))
    out = q_sample(x0, jnp.array([0, 9]), noise, sched)
    ab = np.asarray(sched.alphas_cumprod)
    np.testing.assert_allclose(np.asarray(out[:, 0, 0]), np.sqrt(ab[[0, 9]]), rtol=1e-6)


# ---------------------------------------------------------------------------------------
# loss
# ---------------------------------------------------------------------------------------


def _loss_inputs(b=6):
    k0, k1 = jax.random.split(jax.random.PRNGKey(5))
    x0 = jax.random.normal(k0, (b, H, 2)).at[:, 0].set(0.0)
    goal = jax.random.normal(k1, (b, 2))
    urgency = jnp.full((b,), 40, jnp.int32)
    n_pins = jnp.array([1, 2] * (b // 2), jnp.int32)
    return x0, goal, urgency, n_pins


def _pinned_mask(n_pins, h=H):
    return (jnp.arange(h)[None, :] < n_pins[:, None])[..., None]  # (B, H, 1)


def test_loss_ignores_pinned_waypoints():
    sched = make_schedule(DiffusionConfig(steps=10))
    x0, goal, urgency, n_pins = _loss_inputs()
    key = jax.random.PRNGKey(7)
    base_eps = lambda x, t, g, u, n: 0.3 * x + 0.01 * t[:, None, None]
    garbage = lambda x, t, g, u, n: jnp.where(_pinned_mask(n), 1e3, base_eps(x, t, g, u, n))
    loss_a = diffusion_loss(base_eps, key, x0, goal, urgency, n_pins, sched, 2)
    loss_b = diffusion_loss(garbage, key, x0, goal, urgency, n_pins, sched, 2)
    assert float(loss_a) == float(loss_b)
    # ...while the free waypoints do count
    free_garbage = lambda x, t, g, u, n: jnp.where(_pinned_mask(n), base_eps(x, t, g, u, n), 1e3)
    assert float(diffusion_loss(free_garbage, key, x0, goal, urgency, n_pins, sched, 2)) > 1e4


def test_loss_of_zero_prediction_is_mean_square_noise_on_free_waypoints():
    # epsilon = 0 gives the mean of noise**2 over the free waypoints and both coordinates (~1)
    sched = make_schedule(DiffusionConfig(steps=10))
    x0, goal, urgency, n_pins = _loss_inputs(b=64)
    loss = float(diffusion_loss(lambda x, t, g, u, n: jnp.zeros_like(x), jax.random.PRNGKey(0), x0, goal, urgency, n_pins, sched, 2))
    _, k_noise = jax.random.split(jax.random.PRNGKey(0))
    noise = np.asarray(jax.random.normal(k_noise, x0.shape, x0.dtype))
    free = ~np.asarray(_pinned_mask(n_pins))[..., 0]  # (B, H)
    np.testing.assert_allclose(loss, float(np.mean(noise[free] ** 2)), rtol=1e-5)
    assert 0.8 < loss < 1.2


def test_early_loss_weight_is_a_weighted_mean_that_favours_the_first_free_waypoints():
    # epsilon = 0: the loss is a weighted mean of noise**2; weight 1 + w at the first free waypoint,
    # falling linearly to 1 at `span` waypoints after it; w = 0 is the plain loss bit for bit
    sched = make_schedule(DiffusionConfig(steps=10))
    x0, goal, urgency, n_pins = _loss_inputs(b=8)
    zero = lambda x, t, g, u, n: jnp.zeros_like(x)
    key = jax.random.PRNGKey(0)
    plain = float(diffusion_loss(zero, key, x0, goal, urgency, n_pins, sched, 2))
    assert float(diffusion_loss(zero, key, x0, goal, urgency, n_pins, sched, 2, early_weight=0.0, early_span=3)) == plain
    w, span = 4.0, 3
    loss = float(diffusion_loss(zero, key, x0, goal, urgency, n_pins, sched, 2, early_weight=w, early_span=span))
    _, k_noise = jax.random.split(key)
    noise2 = np.asarray(jax.random.normal(k_noise, x0.shape, x0.dtype)) ** 2  # (B, H, 2)
    weight = np.zeros((x0.shape[0], H))
    for b, n in enumerate(np.asarray(n_pins)):
        for i in range(n, H):
            weight[b, i] = 1.0 + w * max(0.0, 1.0 - (i - n) / span)
    expected = np.sum(weight[..., None] * noise2) / (2.0 * np.sum(weight))
    np.testing.assert_allclose(loss, expected, rtol=1e-5)
    # an error only at the first free waypoint counts more with the weight, one far from the pins less
    first_free = lambda x, t, g, u, n: jnp.where((jnp.arange(H)[None, :] == n[:, None])[..., None], 10.0, 0.0) + 0 * x
    late = lambda x, t, g, u, n: jnp.where((jnp.arange(H) == H - 1)[None, :, None], 10.0, 0.0) + 0 * x
    for fn, more in ((first_free, True), (late, False)):
        a = float(diffusion_loss(fn, key, x0, goal, urgency, n_pins, sched, 2)) - plain
        b = float(diffusion_loss(fn, key, x0, goal, urgency, n_pins, sched, 2, early_weight=w, early_span=span)) - loss
        assert (b > a) == more


def test_early_loss_config_is_checked():
    from mrrd_jax.config import ConfigError

    with pytest.raises(ConfigError, match="early_loss_weight"):
        DiffusionConfig(early_loss_weight=-1.0)
    with pytest.raises(ConfigError, match="early_loss_span"):
        DiffusionConfig(early_loss_span=0)
    with pytest.raises(ConfigError, match="p_velocity"):
        DiffusionConfig(p_velocity=1.5)


def test_loss_feeds_the_model_the_pinned_clean_waypoints():
    sched = make_schedule(DiffusionConfig(steps=10))
    x0, goal, urgency, n_pins = _loss_inputs()
    seen = {}

    def eps_fn(x, t, g, u, n):
        seen.update(x=np.asarray(x), t=np.asarray(t), n=np.asarray(n))
        return jnp.zeros_like(x)

    diffusion_loss(eps_fn, jax.random.PRNGKey(3), x0, goal, urgency, n_pins, sched, 2)
    for b, n in enumerate(np.asarray(n_pins)):
        np.testing.assert_array_equal(seen["x"][b, :n], np.asarray(x0)[b, :n])
    np.testing.assert_array_equal(seen["n"], np.asarray(n_pins))
    assert seen["t"].min() >= 0 and seen["t"].max() < 10


def test_loss_is_deterministic_under_key():
    sched = make_schedule(DiffusionConfig(steps=10))
    x0, goal, urgency, n_pins = _loss_inputs()
    eps = lambda x, t, g, u, n: 0.5 * x
    a = diffusion_loss(eps, jax.random.PRNGKey(11), x0, goal, urgency, n_pins, sched, 2)
    b = diffusion_loss(eps, jax.random.PRNGKey(11), x0, goal, urgency, n_pins, sched, 2)
    c = diffusion_loss(eps, jax.random.PRNGKey(12), x0, goal, urgency, n_pins, sched, 2)
    assert float(a) == float(b) and float(a) != float(c)


# ---------------------------------------------------------------------------------------
# reverse step
# ---------------------------------------------------------------------------------------


def _reverse_inputs():
    k0, k1, k2 = jax.random.split(jax.random.PRNGKey(9), 3)
    x_t = jax.random.normal(k0, (3, H, 2))
    eps = 0.5 * jax.random.normal(k1, (3, H, 2))
    noise = jax.random.normal(k2, (3, H, 2))
    pins = jnp.array([[[0.0, 0.0], [0.1, 0.0]]] * 3)
    n_pins = jnp.array([1, 2, 2], jnp.int32)
    return x_t, eps, noise, pins, n_pins


def test_reverse_step_at_zero_adds_no_noise_and_returns_predicted_x0():
    sched = make_schedule(DiffusionConfig(steps=10))
    x_t, eps, noise, pins, n_pins = _reverse_inputs()
    k0 = jnp.asarray(0, jnp.int32)
    quiet = reverse_step(x_t, eps, sched, k0, jnp.zeros_like(noise), pins, n_pins)
    loud = reverse_step(x_t, eps, sched, k0, 100.0 * noise, pins, n_pins)
    np.testing.assert_array_equal(np.asarray(quiet), np.asarray(loud))
    expected = apply_pins(predict_x0(x_t, eps, sched, k0), pins, n_pins)
    np.testing.assert_allclose(np.asarray(quiet), np.asarray(expected), rtol=1e-5, atol=1e-5)


def test_reverse_step_above_zero_adds_posterior_std_times_noise():
    sched = make_schedule(DiffusionConfig(steps=10))
    x_t, eps, noise, pins, n_pins = _reverse_inputs()
    k = jnp.asarray(5, jnp.int32)
    quiet = reverse_step(x_t, eps, sched, k, jnp.zeros_like(noise), pins, n_pins)
    noisy = reverse_step(x_t, eps, sched, k, noise, pins, n_pins)
    std = float(np.sqrt(sched.posterior_variance[5]))
    assert std > 0
    free = ~np.asarray(_pinned_mask(n_pins))[..., 0]
    diff = np.asarray(noisy - quiet)[free]
    np.testing.assert_allclose(diff, std * np.asarray(noise)[free], rtol=1e-4, atol=1e-5)


def test_reverse_step_keeps_pins_and_applies_mean_shift():
    sched = make_schedule(DiffusionConfig(steps=10))
    x_t, eps, noise, pins, n_pins = _reverse_inputs()
    k = jnp.asarray(3, jnp.int32)
    plain = reverse_step(x_t, eps, sched, k, noise, pins, n_pins)
    shifted = reverse_step(x_t, eps, sched, k, noise, pins, n_pins, mean_shift=0.25)
    for b, n in enumerate([1, 2, 2]):
        np.testing.assert_array_equal(np.asarray(plain)[b, :n], np.asarray(pins)[b, :n])
        np.testing.assert_array_equal(np.asarray(shifted)[b, :n], np.asarray(pins)[b, :n])
    free = ~np.asarray(_pinned_mask(n_pins))[..., 0]
    np.testing.assert_allclose(np.asarray(shifted - plain)[free], 0.25, rtol=1e-5)


def test_reverse_step_clip_bounds_predicted_x0():
    sched = make_schedule(DiffusionConfig(steps=10))
    x_t, eps, noise, pins, n_pins = _reverse_inputs()
    k0 = jnp.asarray(0, jnp.int32)
    out = reverse_step(100.0 * x_t, eps, sched, k0, noise, pins, n_pins, clip=1.5)
    assert float(jnp.max(jnp.abs(out))) <= 1.5 + 1e-6


@pytest.mark.parametrize("solver,eta", [("ddpm", 0.0), ("ddim", 0.0), ("ddim", 1.0)])
def test_full_chain_with_oracle_eps_recovers_x0(solver, eta):
    # a model that knows x0 exactly (eps = (x_t - sqrt(ab) x0) / sqrt(1 - ab)) denoises to x0,
    # whichever update walks the kept steps
    for steps in (None, 4, 2):
        sched = make_schedule(DiffusionConfig(steps=20), steps)
        x0 = jax.random.normal(jax.random.PRNGKey(0), (2, H, 2)).at[:, 0].set(0.0)
        pins = x0[:, :1]
        x = apply_pins(jax.random.normal(jax.random.PRNGKey(1), x0.shape), pins)
        for k in range(sched.num_steps - 1, -1, -1):
            ab = sched.alphas_cumprod[k]
            eps = (x - jnp.sqrt(ab) * x0) / jnp.sqrt(1.0 - ab)
            x = reverse_step(x, eps, sched, jnp.asarray(k), jax.random.normal(jax.random.PRNGKey(k + 10), x.shape), pins,
                             solver=solver, eta=eta)
        np.testing.assert_allclose(np.asarray(x), np.asarray(x0), atol=1e-4)


def test_ddim_step_is_deterministic_at_eta_zero_and_has_the_ddpm_variance_at_eta_one():
    sched = make_schedule(DiffusionConfig(steps=10))
    x_t, eps, noise, pins, n_pins = _reverse_inputs()
    k = jnp.asarray(5, jnp.int32)
    def ddim_step(x, eps, sched, k, noise, pins, n_pins, **kw):
        return reverse_step(x, eps, sched, k, noise, pins, n_pins, solver="ddim", **kw)

    a = ddim_step(x_t, eps, sched, k, noise, pins, n_pins)
    b = ddim_step(x_t, eps, sched, k, 3.0 * noise + 1.0, pins, n_pins)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))  # the noise is not used
    # eta = 1: the noise enters with the DDPM posterior standard deviation
    z = jnp.zeros_like(noise)
    diff = ddim_step(x_t, eps, sched, k, noise, pins, n_pins, eta=1.0) - ddim_step(x_t, eps, sched, k, z, pins, n_pins,
                                                                                  eta=1.0)
    free = np.asarray(diff)[:, 2:]  # the pinned waypoints stay pinned
    np.testing.assert_allclose(free, np.sqrt(float(sched.posterior_variance[5])) * np.asarray(noise)[:, 2:], rtol=1e-4,
                               atol=1e-6)
    # pins and the guidance shift apply as in reverse_step
    shifted = ddim_step(x_t, eps, sched, k, noise, pins, n_pins, mean_shift=0.25)
    np.testing.assert_allclose(np.asarray(shifted - a)[:, 2:], 0.25, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(a)[:, 0], np.asarray(pins)[:, 0])
    np.testing.assert_array_equal(np.asarray(a)[1:, 1], np.asarray(pins)[1:, 1])  # rows with n_pins = 2
    with pytest.raises(ValueError, match="solver"):
        reverse_step(x_t, eps, sched, k, noise, pins, n_pins, solver="euler")
