"""A learned, multi-modal human motion predictor (Flax NNX), trained on ETH/UCY walking.

**What it sees.** For every human: its last ``obs_steps`` positions (0.1 s apart for the planner's
model; the current one last) and the same history of its ``neighbours`` nearest other humans
present now within ``neighbour_radius`` (fixed capacity, masks). All of it is expressed in the
human's own frame: origin at its current position, x along its current heading (not rotated
below ``heading_speed``), divided by ``position_scale``.

**What it says.** ``pred_steps`` future positions, as a residual on the constant-velocity
extrapolation (so a network that outputs zeros is the constant-velocity predictor for humans
faster than ``heading_speed``, and a standstill for slower ones):

- a *point* prediction (one head, trained on the mean displacement error), the predictor's
  single answer;
- K *samples*: with ``decoder="latent"`` a decoder of (history encoding, z), z ~ N(0, I), trained
  with the best-of-K ("variety") loss of Social GAN (Gupta et al., CVPR 2018) without its
  discriminator; with ``decoder="multihead"``, ``heads`` fixed hypotheses trained winner-takes-all
  (the multiple-choice loss of Guzman-Rivera et al., NeurIPS 2012), K of them drawn by the key.

**Interpolated inputs.** On the 0.1 s grid the recordings (2.5 Hz) are a cubic Hermite spline
whose tangents are central differences, so a position between two samples depends on the next
recorded sample as well: histories there carry up to 0.4-0.8 s of recorded future, for training
examples, for the planner-horizon benchmark and for every predictor in a replayed rollout alike
(constant velocity included). The standard protocol (0.4 s, the recorded samples themselves) has
no such leak.

**Short history.** The history mask marks the contiguous run of steps a human has been seen up to
now; steps before it are zeros with the mask False, and training cuts histories to 1 ..
``obs_steps`` - 1 steps at random (``PredictorTrainConfig.short_history``), so a human who just
appeared gets a prediction learned for that case. With one observed step there is no velocity:
the constant-velocity base is a standstill and the network alone says where it goes. In a rollout
at step 0 the timeline has no past; as for the constant-velocity predictor, steps 0 and 1 stand
in for the sensor history a robot has before its first plan (the history is extrapolated back
from their velocity).

**In the planner** (:func:`make_learned_predictor`): the predictor protocol of
:mod:`mrrd_jax.world.predictors`. Rule ``"samples"`` gives the K hypotheses as extra rows,
sample-major (row ``s * M + i`` is sample s of human i): guidance costs a plan against every
hypothesis, and feasibility refuses a plan that comes within the collision distance of more than
``SamplerConfig.human_collision_share`` of a human's hypotheses (0: any one, the union; the
planner needs ``SamplerConfig.human_hypotheses = K`` for a share above 0). Rule ``"point"`` gives
the point prediction only. Rule ``"blend"`` gives ``constant velocity + blend x (point - constant
velocity)``, (M, H, 2): part of the learned correction, the share that carried to scenes the model
never saw (``eval/predictor_holdout.py``: trained on three of the four training scenes, scored on the
fourth, mean ADE 0.292 / 0.277 / 0.289 m at a share of 0 / 0.5 / 1; ``BLEND_WEIGHT``). The constant
velocity is the last observed step's (0 for a human seen once), as in
:func:`mrrd_jax.world.predictors.predict_constant_velocity`. Registered: ``"learned"`` (rule "point",
the one the tuning seed chose), ``"learned_samples"`` (6 hypotheses) and ``"learned_blend"`` (rule
"blend" at ``BLEND_WEIGHT``).
"""

from __future__ import annotations

import functools
import json
import numbers
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from mrrd_jax.config import ConfigError, PredictorConfig, PredictorModelConfig, WorldConfig
from mrrd_jax.world.crowds import Crowd

RULES = ("samples", "point", "blend")  # how the planner uses the prediction (make_learned_predictor)
# the bundled "learned_blend" predictor's share of the learned correction over constant velocity: the
# lowest mean held-out ADE of eval/predictor_holdout.py (leave one training scene out; chosen without
# the evaluation scenes), eval/results/predictor_holdout.json
BLEND_WEIGHT = 0.5
DEFAULT_PLAN_SAMPLES = 6  # hypotheses per human the bundled "learned" predictor gives the planner
BUNDLED_KEY_SEED = 0  # the bundled "learned" predictor draws its hypotheses with fold_in(PRNGKey(0), t0)


class Observation(NamedTuple):
    """What is known of P humans at one step (fixed capacity, masks)."""

    history: jax.Array  # (P, O, 2) m, world positions, the current step last (zeros where not seen)
    history_mask: jax.Array  # (P, O) bool, the contiguous run of seen steps ending now
    neighbours: jax.Array  # (P, N, O, 2) m, the nearest other humans' histories (world frame)
    neighbour_mask: jax.Array  # (P, N, O) bool


# ----------------------------------------------------------------------------------------------
# observation
# ----------------------------------------------------------------------------------------------


def _seen_run(present: jax.Array) -> jax.Array:
    """(..., O) bool -> the steps of the unbroken run of True ending at the last step."""
    return jnp.flip(jnp.cumprod(jnp.flip(present, -1).astype(jnp.int32), axis=-1) > 0, -1)


def observe(positions: jax.Array, present: jax.Array, t0, cfg: PredictorModelConfig) -> Observation:
    """The history and neighbours of every human of a timeline at step ``t0`` (traceable).

    positions (P, S, 2) m and present (P, S) bool on the ``cfg.dt`` grid; t0 () int, clipped to
    [0, S - 1]. Only steps <= t0 are read. Neighbours are the ``cfg.neighbours`` nearest humans
    present at t0 within ``cfg.neighbour_radius`` (nearest first; unused slots masked).
    """
    steps = present.shape[-1]
    t0 = jnp.clip(jnp.asarray(t0, jnp.int32), 0, steps - 1)
    idx = t0 - cfg.obs_steps + 1 + jnp.arange(cfg.obs_steps)
    inside = idx >= 0
    idx = jnp.clip(idx, 0, steps - 1)
    hist = jnp.take(positions, idx, axis=-2)  # (P, O, 2)
    mask = _seen_run(jnp.take(present, idx, axis=-1) & inside)  # (P, O)
    hist = jnp.where(mask[..., None], hist, 0.0)
    return _with_neighbours(hist, mask, cfg)


def _with_neighbours(hist: jax.Array, mask: jax.Array, cfg: PredictorModelConfig) -> Observation:
    p = hist.shape[0]
    if p == 0:  # no humans: empty neighbour tables
        o = hist.shape[1]
        return Observation(hist, mask, jnp.zeros((0, cfg.neighbours, o, 2), hist.dtype),
                           jnp.zeros((0, cfg.neighbours, o), bool))
    here = mask[:, -1]
    now = hist[:, -1]
    dist = jnp.linalg.norm(now[:, None] - now[None], axis=-1)  # (P, P)
    usable = here[:, None] & here[None] & ~jnp.eye(p, dtype=bool) & (dist < cfg.neighbour_radius)
    k = min(cfg.neighbours, max(p - 1, 1))
    neg, order = jax.lax.top_k(jnp.where(usable, -dist, -jnp.inf), k)  # (P, k) nearest first
    found = jnp.isfinite(neg)
    nb = hist[order]  # (P, k, O, 2)
    nb_mask = mask[order] & found[..., None]
    if k < cfg.neighbours:  # fewer humans than neighbour slots: pad
        pad = cfg.neighbours - k
        nb = jnp.concatenate([nb, jnp.zeros((p, pad) + nb.shape[2:], nb.dtype)], axis=1)
        nb_mask = jnp.concatenate([nb_mask, jnp.zeros((p, pad) + nb_mask.shape[2:], bool)], axis=1)
    nb = jnp.where(nb_mask[..., None], nb, 0.0)
    return Observation(hist, mask, nb, nb_mask)


# ----------------------------------------------------------------------------------------------
# frames
# ----------------------------------------------------------------------------------------------


class Frame(NamedTuple):
    origin: jax.Array  # (..., 2) m, the current position
    rotation: jax.Array  # (..., 2, 2), world -> own frame
    speed: jax.Array  # (...,) m/s, current speed along the heading (0 below heading_speed or with one seen step)


def own_frame(history: jax.Array, mask: jax.Array, cfg: PredictorModelConfig) -> Frame:
    """The frame of each human: history (..., O, 2), mask (..., O)."""
    origin = history[..., -1, :]
    moving = mask[..., -2]
    vel = jnp.where(moving[..., None], (history[..., -1, :] - history[..., -2, :]) / cfg.dt, 0.0)
    speed = jnp.linalg.norm(vel, axis=-1)
    turn = speed > cfg.heading_speed
    safe = jnp.where(turn, speed, 1.0)
    c = jnp.where(turn, vel[..., 0] / safe, 1.0)
    s = jnp.where(turn, vel[..., 1] / safe, 0.0)
    rotation = jnp.stack([jnp.stack([c, s], -1), jnp.stack([-s, c], -1)], -2)  # rows: heading, left
    # the speed the constant-velocity base uses is along the heading (below heading_speed: standstill)
    return Frame(origin, rotation, jnp.where(turn, speed, 0.0))


def to_frame(frame: Frame, xy: jax.Array) -> jax.Array:
    """World points (..., T, 2) -> own frame (same shape), T broadcast against the frame."""
    return jnp.einsum("...ij,...tj->...ti", frame.rotation, xy - frame.origin[..., None, :])


def from_frame(frame: Frame, xy: jax.Array) -> jax.Array:
    return jnp.einsum("...ji,...tj->...ti", frame.rotation, xy) + frame.origin[..., None, :]


# ----------------------------------------------------------------------------------------------
# network
# ----------------------------------------------------------------------------------------------


class MLP(nnx.Module):
    """Linear layers with GELU between them."""

    def __init__(self, sizes: tuple[int, ...], *, rngs: nnx.Rngs):
        self.layers = nnx.List([nnx.Linear(a, b, rngs=rngs) for a, b in zip(sizes[:-1], sizes[1:])])

    def __call__(self, x: jax.Array) -> jax.Array:
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = jax.nn.gelu(x)
        return x


class MotionPredictor(nnx.Module):
    """Encoder of (history, neighbours) + point head + sampling decoder."""

    def __init__(self, cfg: PredictorModelConfig, *, rngs: nnx.Rngs):
        o, h, t = cfg.obs_steps, cfg.hidden, cfg.pred_steps
        self.cfg = cfg
        self.agent = MLP((3 * o + 1, h, h), rngs=rngs)
        self.neighbour = MLP((3 * o, h, h), rngs=rngs)
        self.encoder = MLP((2 * h, h, h), rngs=rngs)
        self.point = MLP((h, h, 2 * t), rngs=rngs)
        if cfg.decoder == "latent":
            self.decoder = MLP((h + cfg.latent, h, h, 2 * t), rngs=rngs)
        else:
            self.decoder = MLP((h, h, h, 2 * t * cfg.heads), rngs=rngs)

    def encode(self, obs: Observation) -> tuple[jax.Array, Frame]:
        """(B, hidden) encodings and the B humans' frames."""
        cfg = self.cfg
        frame = own_frame(obs.history, obs.history_mask, cfg)
        own = jnp.where(obs.history_mask[..., None], to_frame(frame, obs.history), 0.0) / cfg.position_scale
        agent_in = jnp.concatenate([own.reshape(own.shape[0], -1), obs.history_mask.astype(own.dtype),
                                    (frame.speed / cfg.position_scale)[:, None]], -1)
        # neighbours in the human's frame: (B, N, O, 2)
        rel = jnp.einsum("bij,bntj->bnti", frame.rotation, obs.neighbours - frame.origin[:, None, None])
        rel = jnp.where(obs.neighbour_mask[..., None], rel, 0.0) / cfg.position_scale
        nb_in = jnp.concatenate([rel.reshape(rel.shape[:2] + (-1,)), obs.neighbour_mask.astype(rel.dtype)], -1)
        nb_feat = self.neighbour(nb_in)  # (B, N, h)
        any_nb = jnp.any(obs.neighbour_mask, axis=-1)  # (B, N)
        pooled = jnp.max(jnp.where(any_nb[..., None], nb_feat, -1e9), axis=1)
        pooled = jnp.where(jnp.any(any_nb, axis=1)[:, None], pooled, 0.0)
        return self.encoder(jnp.concatenate([self.agent(agent_in), pooled], -1)), frame

    def base(self, frame: Frame) -> jax.Array:
        """(B, T, 2) the constant-velocity extrapolation in the own frame, in model units."""
        t = jnp.arange(1, self.cfg.pred_steps + 1, dtype=frame.speed.dtype) * self.cfg.dt
        along = frame.speed[:, None] * t[None] / self.cfg.position_scale
        return jnp.stack([along, jnp.zeros_like(along)], -1)

    def point_prediction(self, enc: jax.Array, frame: Frame) -> jax.Array:
        """(B, T, 2) in the own frame, model units."""
        return self.base(frame) + self.point(enc).reshape(enc.shape[0], self.cfg.pred_steps, 2)

    def samples(self, enc: jax.Array, frame: Frame, *, key: jax.Array, k: int) -> jax.Array:
        """(K, B, T, 2) in the own frame, model units."""
        cfg, b = self.cfg, enc.shape[0]
        if cfg.decoder == "latent":
            z = jax.random.normal(key, (k, b, cfg.latent), enc.dtype)
            inp = jnp.concatenate([jnp.broadcast_to(enc, (k,) + enc.shape), z], -1)
            res = self.decoder(inp).reshape(k, b, cfg.pred_steps, 2)
        else:
            if k > cfg.heads:
                raise ValueError(f"learned predictor: {k} samples asked of a multihead decoder with {cfg.heads} heads")
            heads = self.decoder(enc).reshape(b, cfg.heads, cfg.pred_steps, 2)
            pick = jax.random.permutation(key, cfg.heads)[:k]
            res = jnp.moveaxis(heads[:, pick], 1, 0)
        return self.base(frame)[None] + res

    def all_heads(self, enc: jax.Array, frame: Frame) -> jax.Array:
        """(heads, B, T, 2): every hypothesis of a multihead decoder (own frame, model units)."""
        b = enc.shape[0]
        heads = self.decoder(enc).reshape(b, self.cfg.heads, self.cfg.pred_steps, 2)
        return self.base(frame)[None] + jnp.moveaxis(heads, 1, 0)


def create_predictor(cfg: PredictorModelConfig, key: jax.Array) -> MotionPredictor:
    return MotionPredictor(cfg, rngs=nnx.Rngs(params=key))


def predictor_graphdef(cfg: PredictorModelConfig) -> nnx.GraphDef:
    model = nnx.eval_shape(lambda: create_predictor(cfg, jax.random.key(0)))
    return nnx.split(model, nnx.Param)[0]


def abstract_predictor_params(cfg: PredictorModelConfig):
    model = nnx.eval_shape(lambda: create_predictor(cfg, jax.random.key(0)))
    return nnx.split(model, nnx.Param)[1]


def predict(graphdef, params, obs: Observation, *, key: jax.Array, samples: int) -> tuple[jax.Array, jax.Array]:
    """World-frame predictions of P humans: (point (P, T, 2) m, samples (K, P, T, 2) m).

    Pure and jittable; the same key gives the same samples. Humans not seen now get garbage-free
    zeros-based predictions; mask them with ``obs.history_mask[:, -1]``.
    """
    model = nnx.merge(graphdef, params)
    cfg = model.cfg
    enc, frame = model.encode(obs)
    point = from_frame(frame, model.point_prediction(enc, frame) * cfg.position_scale)
    if samples == 0:
        return point, jnp.zeros((0,) + point.shape, point.dtype)
    own = model.samples(enc, frame, key=key, k=samples) * cfg.position_scale  # (K, P, T, 2)
    many = jax.vmap(lambda s: from_frame(frame, s))(own)
    return point, many


# ----------------------------------------------------------------------------------------------
# the predictor protocol
# ----------------------------------------------------------------------------------------------


def _start_backfill(obs: Observation, positions, present, t0, cfg: PredictorModelConfig) -> Observation:
    """At t0 = 0: the history of each human seen at steps 0 and 1, extrapolated back (see module)."""
    steps = present.shape[-1]
    nxt = jnp.minimum(1, steps - 1)
    p1, ok1 = positions[:, nxt], present[:, nxt] & (nxt > 0)
    here = obs.history_mask[:, -1]
    use = (jnp.asarray(t0) <= 0) & here & ok1 & ~obs.history_mask[:, -2]
    vel = (p1 - obs.history[:, -1]) / cfg.dt
    o = cfg.obs_steps
    back = obs.history[:, -1:] + (jnp.arange(o) - (o - 1))[None, :, None] * cfg.dt * vel[:, None]
    hist = jnp.where(use[:, None, None], back, obs.history)
    mask = jnp.where(use[:, None], True, obs.history_mask)
    return _with_neighbours(hist, mask, cfg)


def make_learned_predictor(cfg: PredictorConfig, params: Any, *, key: jax.Array,
                           samples: int = DEFAULT_PLAN_SAMPLES, rule: str = "samples", blend: float = BLEND_WEIGHT,
                           dt: float = WorldConfig.dt):
    """A predictor ``predict(crowd, t0, horizon) -> (positions, present)`` (pure, jittable) for the
    rollouts and :func:`mrrd_jax.world.predictors.register_predictor`.

    rule "samples": rows (samples * M, H, 2), sample-major, each hypothesis drawn with
    ``fold_in(key, t0)``; rule "point": the point prediction, (M, H, 2); rule "blend": constant
    velocity + ``blend`` x (point - constant velocity), (M, H, 2), blend in [0, 1]. Index 0 is the current
    position; steps past the model's ``pred_steps`` continue at the last predicted velocity.
    dt: s, the step of the crowds it will read (the rollouts' ``WorldConfig.dt``); a model trained
    on another step is refused. key: a raw ``PRNGKey`` or a typed ``jax.random.key``.
    """
    if rule not in RULES:
        raise ValueError(f"make_learned_predictor: rule must be one of {RULES}, got {rule!r}")
    if rule == "samples" and (isinstance(samples, bool) or not isinstance(samples, int) or samples < 1):
        raise ValueError(f"make_learned_predictor: samples must be an int >= 1, got {samples!r}")
    if rule == "blend" and (isinstance(blend, bool) or not isinstance(blend, numbers.Real)
                            or not np.isfinite(blend) or not 0.0 <= blend <= 1.0):
        raise ValueError(f"make_learned_predictor: blend must be a number in [0, 1], got {blend!r}")
    mc = cfg.model
    if abs(mc.dt - dt) > 1e-9:
        raise ValueError(f"make_learned_predictor: the model predicts at dt = {mc.dt} s, the crowds are on "
                         f"dt = {dt} s (a standard-protocol model is for the 0.4 s benchmark, not the planner)")
    graphdef = predictor_graphdef(mc)
    if jnp.issubdtype(jnp.asarray(key).dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    # concrete host copies: this may run while a rollout is being traced, and must not capture tracers
    params = jax.tree.map(np.asarray, params)
    key = np.asarray(key)

    def fn(crowd: Crowd, t0, horizon: int):
        if not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"predictor: horizon must be a positive int, got {horizon!r}")
        t0 = jnp.clip(jnp.asarray(t0, jnp.int32), 0, crowd.present.shape[-1] - 1)
        obs = observe(crowd.positions, crowd.present, t0, mc)
        obs = _start_backfill(obs, crowd.positions, crowd.present, t0, mc)
        point, many = predict(graphdef, params, obs, key=jax.random.fold_in(key, t0),
                              samples=samples if rule == "samples" else 0)
        here = obs.history_mask[:, -1]  # (M,)
        now = crowd.positions[:, t0]  # (M, 2)
        if rule == "samples":
            paths = many.reshape((-1,) + many.shape[2:])  # (R, T, 2)
        elif rule == "blend":
            paths = _blend_with_constant_velocity(obs, point, float(blend), mc.dt)
        else:
            paths = point
        reps = paths.shape[0] // now.shape[0]
        start = jnp.tile(now, (reps, 1))
        full = jnp.concatenate([start[:, None], paths], axis=1)  # (R, T + 1, 2)
        full = _fit_horizon(full, horizon)
        present = jnp.broadcast_to(jnp.tile(here, reps)[:, None], (full.shape[0], horizon))
        full = jnp.where(present[..., None], full, start[:, None])
        return full.astype(crowd.positions.dtype), present

    return fn


def _blend_with_constant_velocity(obs: Observation, point: jax.Array, weight: float, dt: float) -> jax.Array:
    """constant velocity + weight x (point - constant velocity): (P, T, 2) m, steps 1 .. T ahead.

    obs: the P humans' observed histories (``history`` (P, L, 2) m, ``history_mask`` (P, L)); point:
    (P, T, 2) m, the point prediction; weight: the share of the learned correction, in [0, 1], no unit;
    dt: s per step. The velocity is the last observed step's, 0 where the human was seen only now."""
    last, prev = obs.history[:, -1], obs.history[:, -2]  # (P, 2)
    moving = obs.history_mask[:, -1] & obs.history_mask[:, -2]
    velocity = jnp.where(moving[:, None], (last - prev) / dt, 0.0)  # m/s
    ahead = dt * jnp.arange(1, point.shape[1] + 1, dtype=point.dtype)  # s
    straight = last[:, None] + ahead[None, :, None] * velocity[:, None]
    return straight + weight * (point - straight)


def _fit_horizon(paths: jax.Array, horizon: int) -> jax.Array:
    """(R, L, 2) -> (R, horizon, 2): cut, or continued at the last step's velocity."""
    length = paths.shape[1]
    if horizon <= length:
        return paths[:, :horizon]
    step = paths[:, -1] - paths[:, -2]
    extra = paths[:, -1:] + jnp.arange(1, horizon - length + 1)[None, :, None] * step[:, None]
    return jnp.concatenate([paths, extra], axis=1)


# ----------------------------------------------------------------------------------------------
# weights on disk
# ----------------------------------------------------------------------------------------------

BUNDLED_DIR = Path(__file__).resolve().parent.parent / "assets" / "predictor"
CONFIG_FILE = "config.json"
PARAMS_DIR = "params"
CARD_FILE = "model_card.json"


def read_predictor_config(path: str | Path) -> PredictorConfig:
    from mrrd_jax.checkpoint import CheckpointError

    file = Path(path) / CONFIG_FILE
    if not file.is_file():
        raise CheckpointError(f"{path}: no {CONFIG_FILE} (not a predictor directory)")
    try:
        cfg = PredictorConfig.from_json(file.read_text(), str(file))
    except ConfigError as exc:
        raise CheckpointError(f"{file}: not a predictor config: {exc}") from exc
    return cfg


def export_predictor(path: str | Path, params: Any, cfg: PredictorConfig, card: dict | None = None) -> Path:
    """Write a predictor directory: config.json, params/ (orbax), model_card.json, manifest."""
    from mrrd_jax.checkpoint import write_weights

    path = Path(path).resolve()
    path.mkdir(parents=True, exist_ok=True)
    (path / CONFIG_FILE).write_text(cfg.to_json())
    write_weights(path, params, card)
    return path


def load_predictor(path: str | Path) -> tuple[PredictorConfig, Any]:
    """(config, weights) of an exported predictor directory, or of a ``train-predictor`` run
    directory (its latest checkpoint's EMA weights). CheckpointError naming the path and the
    problem: missing files, a manifest mismatch, weights that do not fit the config."""
    from mrrd_jax.checkpoint import (CheckpointError, _restore_pytree, _stored_shape_mismatches, check_array_store,
                                     verify_manifest)

    path = Path(path).resolve()
    if not path.is_dir():
        raise CheckpointError(f"predictor directory {path} does not exist")
    verify_manifest(path)
    cfg = read_predictor_config(path)
    target = abstract_predictor_params(cfg.model)
    if not (path / PARAMS_DIR).is_dir():
        from mrrd_jax.predictor_train import restore_predictor_ema

        params = restore_predictor_ema(path, cfg)
        if not all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(params)):
            raise CheckpointError(f"{path}: predictor weights contain NaN or infinite values")
        return cfg, params
    try:
        stored = check_array_store(path / PARAMS_DIR)
    except Exception as exc:
        raise CheckpointError(f"{path}: cannot read the predictor weights ({type(exc).__name__}: {exc})") from exc
    problems = _stored_shape_mismatches(target, stored)
    if stored and not problems and len(stored) != len(jax.tree.leaves(target)):
        problems = [f"{len(stored)} stored arrays, the config's model has {len(jax.tree.leaves(target))}"]
    if stored and not problems:
        names = set(stored)
        from mrrd_jax.checkpoint import _orbax_name

        expected = {_orbax_name(k) for k, _ in jax.tree_util.tree_flatten_with_path(target)[0]}
        if names != expected:
            missing = sorted(expected - names)[:3]
            problems = [f"arrays the config's model needs are not stored: {missing}"]
    if problems:
        raise CheckpointError(f"{path}: the stored predictor weights do not match {CONFIG_FILE} "
                              f"({'; '.join(problems[:5])})")
    params = _restore_pytree(path / PARAMS_DIR, target, str(path))
    if not all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(params)):
        raise CheckpointError(f"{path}: predictor weights contain NaN or infinite values")
    return cfg, params


@functools.lru_cache(maxsize=1)
def bundled_predictor() -> tuple[PredictorConfig, Any]:
    """(config, weights) of the predictor shipped in ``mrrd_jax/assets/predictor`` (read once)."""
    return load_predictor(BUNDLED_DIR)


@functools.lru_cache(maxsize=3)
def _bundled_fn(rule: str, blend: float = BLEND_WEIGHT):
    cfg, params = bundled_predictor()
    with jax.ensure_compile_time_eval():  # first called inside a traced rollout: build concrete values
        key = jax.random.PRNGKey(BUNDLED_KEY_SEED)
    return make_learned_predictor(cfg, params, key=key, rule=rule, blend=blend)


def predict_learned(crowd: Crowd, t0, horizon: int) -> tuple[jax.Array, jax.Array]:
    """The bundled predictor's point prediction (rule "point"): rows (M, H, 2). The rule the
    measurements chose (eval/results/tune_learned.json): with the hypotheses as rows the planner
    was slower and collided no less."""
    return _bundled_fn("point")(crowd, t0, horizon)


def predict_learned_samples(crowd: Crowd, t0, horizon: int) -> tuple[jax.Array, jax.Array]:
    """The bundled predictor's ``DEFAULT_PLAN_SAMPLES`` hypotheses per human (rule "samples"):
    rows (6 M, H, 2), sample-major."""
    return _bundled_fn("samples")(crowd, t0, horizon)


def predict_learned_blend(crowd: Crowd, t0, horizon: int) -> tuple[jax.Array, jax.Array]:
    """The bundled predictor's point prediction blended with constant velocity at ``BLEND_WEIGHT``
    (rule "blend"): rows (M, H, 2)."""
    return _bundled_fn("blend", blend=BLEND_WEIGHT)(crowd, t0, horizon)


def write_predictor_card(path: str | Path) -> None:
    """MODEL_CARD.md of an exported predictor directory, from its model_card.json (then the manifest
    is refreshed)."""
    from mrrd_jax.checkpoint import write_manifest

    path = Path(path)
    card = json.loads((path / CARD_FILE).read_text())
    mc, tr = card["config"]["model"], card["training"]
    lines = [
        "# Learned human motion predictor", "",
        f"- Network: `mrrd_jax.world.learned.MotionPredictor`, decoder `{mc['decoder']}`, hidden {mc['hidden']}, "
        f"{card['parameters']} parameters.",
        f"- Sees {mc['obs_steps']} positions ({mc['dt']} s apart) of each human and of its {mc['neighbours']} nearest "
        f"neighbours within {mc['neighbour_radius']} m; predicts {mc['pred_steps']} positions "
        f"({mc['pred_steps'] * mc['dt']:.1f} s).",
        f"- Data: {tr['data']['protocol']} protocol; trained on {', '.join(tr['data']['train'])} "
        f"({tr['data']['train_examples']} examples), validated on {', '.join(tr['data']['val'])} "
        f"({tr['data']['val_examples']} examples).",
        f"- Trained {tr['final_step']} steps of {card['config']['train']['batch_size']} examples"
        + (f" ({tr['steps_per_s']:.0f} steps/s on the training machine)." if tr.get("steps_per_s") else "."),
        "- Validation (EMA weights): point prediction ADE {:.3f} m, best of {} ADE {:.3f} m.".format(
            tr["validation"].get("val_point_ade", float("nan")),
            card["config"]["train"]["samples"] if mc["decoder"] == "latent" else mc["heads"],
            tr["validation"].get("val_best_ade", float("nan"))),
    ]
    if "benchmark" in card:
        lines += ["", "## Accuracy (eval/bench_predictor.py)", ""] + [f"- {line}" for line in card["benchmark"]]
    lines += ["", "Data terms: ETH/UCY, research use only under the original datasets' terms "
              "(see shared/data/eth_ucy/README.md). Only the weights are bundled, no data."]
    (path / "MODEL_CARD.md").write_text("\n".join(lines) + "\n")
    write_manifest(path)
