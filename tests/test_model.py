"""Tests of mrrd_jax.model: the temporal U-net and its conditioning."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from conftest import TINY_HORIZON, tiny_model_config
from mrrd_jax.model import TemporalUNet, count_params, create_model, sinusoidal_embedding, urgency_index

B = 4  # batch used by every forward call here (one compile)


@pytest.fixture(scope="module")
def mcfg():
    return tiny_model_config()


@pytest.fixture(scope="module")
def forward(mcfg):
    """Jitted forward of a tiny model whose zero-initialised output layer is randomised.

    The real output layer starts at zero (so the untrained model predicts eps = 0); with it,
    every conditioning test would compare zeros with zeros.
    """
    model = create_model(mcfg, jax.random.PRNGKey(0))
    model.out.kernel[...] = 0.3 * jax.random.normal(jax.random.PRNGKey(1), model.out.kernel.shape)
    graphdef, state = nnx.split(model)

    @jax.jit
    def fwd(x, t, goal, urgency, n_pins):
        return nnx.merge(graphdef, state)(x, t, goal, urgency, n_pins)

    return fwd


def _inputs(mcfg, seed=0):
    kx, kg = jax.random.split(jax.random.PRNGKey(seed))
    x = jax.random.normal(kx, (B, mcfg.horizon, 2))
    t = jnp.array([0, 3, 5, 9], jnp.int32)
    goal = jax.random.normal(kg, (B, 2))
    urgency = jnp.array([20, 25, 30, 40], jnp.int32)
    n_pins = jnp.array([1, 2, 1, 2], jnp.int32)
    return x, t, goal, urgency, n_pins


def _max_diff(a, b) -> float:
    return float(jnp.max(jnp.abs(a - b)))


def test_output_shape_and_finite(forward, mcfg):
    out = forward(*_inputs(mcfg))
    assert out.shape == (B, TINY_HORIZON, 2)
    assert out.dtype == jnp.float32
    assert bool(jnp.all(jnp.isfinite(out)))


def test_untrained_model_predicts_zero_noise(mcfg):
    # the output convolution is zero-initialised: the initial loss is the zero-noise baseline 1.0
    model = create_model(mcfg, jax.random.PRNGKey(0))
    out = model(*_inputs(mcfg))
    np.testing.assert_array_equal(np.asarray(out), 0.0)


def test_output_depends_on_goal(forward, mcfg):
    x, t, goal, u, n = _inputs(mcfg)
    base = forward(x, t, goal, u, n)
    moved = forward(x, t, goal + jnp.array([0.5, -0.3]), u, n)
    assert _max_diff(base, moved) > 1e-4


def test_output_depends_on_urgency(forward, mcfg):
    x, t, goal, u, n = _inputs(mcfg)
    base = forward(x, t, goal, u, n)
    other = forward(x, t, goal, u + 5, n)  # all still inside [u_min, u_max)
    assert _max_diff(base, other) > 1e-4


def test_output_depends_on_n_pins(forward, mcfg):
    x, t, goal, u, n = _inputs(mcfg)
    base = forward(x, t, goal, u, n)
    flipped = forward(x, t, goal, u, 3 - n)  # 1 <-> 2: velocity known / unknown
    per_row = jnp.max(jnp.abs(base - flipped), axis=(1, 2))
    assert bool(jnp.all(per_row > 1e-5)), per_row


def test_output_depends_on_step(forward, mcfg):
    x, t, goal, u, n = _inputs(mcfg)
    assert _max_diff(forward(x, t, goal, u, n), forward(x, t + 1, goal, u, n)) > 1e-4


def test_rows_are_independent(forward, mcfg):
    # GroupNorm normalises per sample: changing row 0 must not change rows 1..B-1
    x, t, goal, u, n = _inputs(mcfg)
    base = forward(x, t, goal, u, n)
    changed = forward(x.at[0].multiply(3.0), t, goal.at[0].set(5.0), u.at[0].set(47), n)
    assert _max_diff(base[0], changed[0]) > 1e-4
    np.testing.assert_allclose(np.asarray(base[1:]), np.asarray(changed[1:]), rtol=0, atol=1e-6)


def test_out_of_range_urgency_is_clamped_to_the_trained_range(forward, mcfg):
    x, t, goal, _, n = _inputs(mcfg)
    lo, hi = mcfg.u_min, mcfg.u_max - 1
    at_lo = forward(x, t, goal, jnp.full((B,), lo, jnp.int32), n)
    below = forward(x, t, goal, jnp.full((B,), lo - 10, jnp.int32), n)
    at_hi = forward(x, t, goal, jnp.full((B,), hi, jnp.int32), n)
    above = forward(x, t, goal, jnp.full((B,), 10_000, jnp.int32), n)
    np.testing.assert_array_equal(np.asarray(below), np.asarray(at_lo))
    np.testing.assert_array_equal(np.asarray(above), np.asarray(at_hi))
    assert _max_diff(at_lo, at_hi) > 1e-4


def test_urgency_index_clamps_explicitly(mcfg):
    n = mcfg.u_max - mcfg.u_min
    u = jnp.array([-5, 0, mcfg.u_min - 1, mcfg.u_min, mcfg.u_min + 7, mcfg.u_max - 1, mcfg.u_max, 10**6])
    idx = urgency_index(u, mcfg)
    assert idx.dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(idx), [0, 0, 0, 0, 7, n - 1, n - 1, n - 1])
    assert int(jnp.min(idx)) >= 0 and int(jnp.max(idx)) < mcfg.num_urgencies


def test_horizon_not_divisible_by_downsampling_raises():
    cfg = tiny_model_config(horizon=18, channel_mults=(1, 2, 4))  # 18 % 4 != 0
    with pytest.raises(ValueError, match=r"horizon=18 must be divisible by 2\*\*\(levels-1\)=4"):
        create_model(cfg, jax.random.PRNGKey(0))


def test_horizon_divisible_builds():
    cfg = tiny_model_config(horizon=20, channel_mults=(1, 2, 4), u_min=20)  # 20 % 4 == 0
    assert isinstance(create_model(cfg, jax.random.PRNGKey(0)), TemporalUNet)


def test_init_is_deterministic_under_key(mcfg):
    p0 = nnx.state(create_model(mcfg, jax.random.PRNGKey(3)), nnx.Param)
    p1 = nnx.state(create_model(mcfg, jax.random.PRNGKey(3)), nnx.Param)
    p2 = nnx.state(create_model(mcfg, jax.random.PRNGKey(4)), nnx.Param)
    leaves0, leaves1, leaves2 = (jax.tree.leaves(p) for p in (p0, p1, p2))
    assert all(np.array_equal(a, b) for a, b in zip(leaves0, leaves1))
    assert not all(np.array_equal(a, b) for a, b in zip(leaves0, leaves2))


def test_count_params_matches_leaf_sizes(mcfg):
    params = nnx.state(create_model(mcfg, jax.random.PRNGKey(0)), nnx.Param)
    expected = sum(int(np.prod(x.shape)) for x in jax.tree.leaves(params))
    assert count_params(params) == expected > 0
    # the urgency table has one row per trained urgency
    model = create_model(mcfg, jax.random.PRNGKey(0))
    assert model.urgency_table.embedding.shape == (mcfg.num_urgencies, mcfg.context_dim)


def test_sinusoidal_embedding_shape_and_values():
    e = sinusoidal_embedding(jnp.array([0, 1, 7]), 8)
    assert e.shape == (3, 8)
    # step 0: sin(0) = 0 for the first half, cos(0) = 1 for the second
    np.testing.assert_allclose(np.asarray(e[0]), [0, 0, 0, 0, 1, 1, 1, 1], atol=1e-7)
    # highest frequency is 1 rad per step
    np.testing.assert_allclose(float(e[2, 0]), np.sin(7.0), rtol=1e-6)


def test_mish_matches_textbook_form_and_is_finite():
    from mrrd_jax.model import mish

    x = jnp.concatenate([jnp.linspace(-30.0, 30.0, 2001), jnp.array([-1e4, -100.0, 0.0, 19.99, 20.0, 20.01, 100.0, 1e4])])
    textbook = x * jnp.tanh(jax.nn.softplus(x))
    got = mish(x)
    assert bool(jnp.all(jnp.isfinite(got)))
    np.testing.assert_allclose(np.asarray(got), np.asarray(textbook), rtol=2e-6, atol=1e-6)
    grad = jax.vmap(jax.grad(mish))(x)
    assert bool(jnp.all(jnp.isfinite(grad)))
    np.testing.assert_allclose(float(jax.grad(mish)(0.0)), 0.6, rtol=1e-6)  # tanh(log 2) = 0.6


def _library_group_norm(layer, x):
    """The flax library's GroupNorm forward with ``layer``'s parameters (the reference)."""
    return nnx.GroupNorm.__call__(layer, x)


@pytest.mark.parametrize("channels,groups,length", [(16, 8, 32), (32, 8, 16), (64, 8, 8), (12, 4, 5)])
def test_group_norm_rewrite_equals_the_library_layer_on_random_inputs(channels, groups, length):
    from mrrd_jax.model import GroupNorm

    layer = GroupNorm(channels, num_groups=groups, rngs=nnx.Rngs(0))
    key_s, key_b, key_x = jax.random.split(jax.random.PRNGKey(channels), 3)
    layer.scale[...] = 1.0 + 0.5 * jax.random.normal(key_s, (channels,))
    layer.bias[...] = 0.5 * jax.random.normal(key_b, (channels,))
    # offset and scaled inputs: E[x^2] - E[x]^2 must stay accurate away from zero mean
    x = 3.0 + 2.0 * jax.random.normal(key_x, (6, length, channels))
    got, want = layer(x), _library_group_norm(layer, x)
    assert got.shape == want.shape
    assert _max_diff(got, want) < 1e-5
    # a constant row (zero variance, where both layers only amplify rounding) stays finite
    const = jnp.full((1, length, channels), 0.7)
    assert bool(jnp.all(jnp.isfinite(layer(const))))


def test_group_norm_rewrite_equals_the_library_layer_on_the_bundled_weights(monkeypatch):
    from mrrd_jax.model import GroupNorm
    from mrrd_jax.planner import load_planner

    planner = load_planner()
    model = nnx.merge(planner.graphdef, planner.params)
    norms = [m for _, m in nnx.iter_graph(model) if isinstance(m, GroupNorm)]
    assert len(norms) > 10  # every residual block has two
    for i, layer in enumerate(norms):  # each layer on random inputs of its width
        x = jax.random.normal(jax.random.PRNGKey(i), (5, 16, layer.scale.shape[0])) * 2.0 - 1.0
        assert _max_diff(layer(x), _library_group_norm(layer, x)) < 1e-5
    h = planner.horizon
    kx, kg = jax.random.split(jax.random.PRNGKey(3))
    args = (jax.random.normal(kx, (8, h, 2)), jnp.arange(8, dtype=jnp.int32), 0.3 * jax.random.normal(kg, (8, 2)),
            jnp.linspace(40, 150, 8).astype(jnp.int32), jnp.array([1, 2] * 4, jnp.int32))
    fast = model(*args)
    monkeypatch.setattr(GroupNorm, "__call__", _library_group_norm)
    reference = model(*args)
    assert _max_diff(fast, reference) < 1e-5
    assert _max_diff(fast, jnp.zeros_like(fast)) > 1e-2  # the bundled model predicts real noise


# ---------------------------------------------------------------------------------------
# The pinned velocity in the context (ModelConfig.velocity_context, issue 14's join)
# ---------------------------------------------------------------------------------------


def _context(cfg, x, n_pins):
    model = create_model(cfg, jax.random.PRNGKey(0))
    t = jnp.array([3, 3, 3, 3], jnp.int32)
    goal = jnp.ones((B, 2)) * 0.2
    urgency = jnp.full((B,), 30, jnp.int32)
    return np.asarray(model.embed_context(t, goal, urgency, n_pins, x))


def test_velocity_context_reads_the_pinned_velocity_only_in_its_own_mode():
    from mrrd_jax.diffusion import VELOCITY_IN_CONTEXT

    cfg = tiny_model_config(velocity_context=True)
    x = jax.random.normal(jax.random.PRNGKey(2), (B, TINY_HORIZON, 2)).at[:, 0].set(0.0)
    shown = jnp.full((B,), VELOCITY_IN_CONTEXT, jnp.int32)
    two, one = jnp.full((B,), 2, jnp.int32), jnp.full((B,), 1, jnp.int32)
    turned = x.at[:, 1].add(jnp.array([0.01, -0.02]))  # another pinned velocity
    later = x.at[:, 2:].add(0.5)  # free waypoints only
    base = _context(cfg, x, shown)
    assert np.max(np.abs(_context(cfg, turned, shown) - base)) > 1e-6
    np.testing.assert_array_equal(_context(cfg, later, shown), base)
    # pinned but not shown (2), or only the start pinned (1: waypoint 1 is noise): not read
    for n in (two, one):
        np.testing.assert_array_equal(_context(cfg, turned, n), _context(cfg, x, n))
    # the three modes are told apart
    assert np.max(np.abs(_context(cfg, x, two) - base)) > 1e-6
    assert np.max(np.abs(_context(cfg, x, one) - _context(cfg, x, two))) > 1e-6


def test_default_model_has_no_velocity_context_and_ignores_x():
    cfg = tiny_model_config()
    assert cfg.velocity_context is False
    x = jax.random.normal(jax.random.PRNGKey(2), (B, TINY_HORIZON, 2))
    two = jnp.full((B,), 2, jnp.int32)
    np.testing.assert_array_equal(_context(cfg, x.at[:, 1].add(0.3), two), _context(cfg, x, two))
    # the context MLP of the goal keeps its input width (goal + flag): old checkpoints load unchanged
    model = create_model(cfg, jax.random.PRNGKey(0))
    widened = create_model(tiny_model_config(velocity_context=True), jax.random.PRNGKey(0))
    assert count_params(nnx.state(widened, nnx.Param)) - count_params(nnx.state(model, nnx.Param)) == 3 * cfg.context_dim


def test_bundled_model_directory_predates_the_join_options_and_loads_as_before():
    # config.json written before ModelConfig.velocity_context / DiffusionConfig.early_loss_weight
    import json

    from mrrd_jax.checkpoint import read_config
    from mrrd_jax.planner import BUNDLED_MODEL

    stored = json.loads((BUNDLED_MODEL / "config.json").read_text())
    assert "velocity_context" not in stored["model"] and "early_loss_weight" not in stored["diffusion"]
    cfg = read_config(BUNDLED_MODEL)
    assert cfg.model.velocity_context is False and cfg.diffusion.early_loss_weight == 0.0
