"""Reactive safety layer: every executed 0.1 s step, the velocity nearest the plan that stays safe.

Between two plans a robot executes K steps of its segment open loop; the humans it planned
around are predictions. This layer runs at EVERY executed step, with what a sensor gives at
that step (the humans' current positions and finite-difference velocities, no future), and
replaces the plan's next position by the closest one that keeps the robot safe.

Formulation (per robot i, in velocity space; ``v`` is the velocity over the next step, so the
next position is ``p_i + v dt``)::

    minimise  |v - v_nom|^2,      v_nom = (nominal next position - p_i) / dt
    subject to
      |v| <= v_max,  |v - v_i| <= a_max dt                         (physical limits)
      n_l . v >= b_l   for the ORCA half-plane of each nearby robot (half responsibility)
      n_o . v >= -(sdf_o(p_i) - d_o) / tau_o   for the two nearest obstacles   (barrier)
      n_l . v >= b_l   for the ORCA half-plane of each nearby human (full responsibility)

* Humans and robots: optimal reciprocal collision avoidance (J. van den Berg, S. J. Guy,
  M. Lin, D. Manocha, "Reciprocal n-body collision avoidance", ISRR 2011). For a neighbour at
  relative position p with relative velocity w = v_i - v_j (v_i: the robot's current velocity,
  v_j: a human's observed velocity or another robot's current velocity), the velocity obstacle
  VO^tau is the set of relative velocities that bring the centres closer than R within the
  look-ahead tau; u is the smallest change of w that leaves it and n the outward normal there.
  The robot must pick ``v . n >= (v_i + r u) . n``, with responsibility r = 1 towards humans
  (they are not assumed to avoid the robot, so the robot takes all of it) and r = 1/2 towards
  robots (every robot runs this layer with the same current velocities, so the two halves add
  up). Already
  closer than R, the half-plane asks to get out within one step dt (ORCA's rule). R is the
  collision distance plus a margin: 0.45 m + ``human_margin`` for humans, 0.30 m +
  ``robot_margin`` for robots.
* Side step (``side_step_speed`` > 0, :func:`side_step`): ORCA picks the admissible velocity
  nearest the plan, and against a walker who does not yield that is to back off along his
  path at his speed, step after step: a robot caught in front of a pair walking side by side
  was pushed 15 m, out of the map, in the replayed crowds. Where the plan's step violates a
  human's half-plane against its normal, the nominal is turned into a step out of that
  walker's path (perpendicular to his heading, on the side the robot already drifts to), with
  the robot's motion along his heading kept, so the projection slips the robot out of the way
  (this project's rule, not from a paper: it changes only the objective, never a constraint,
  so every guarantee above is kept).
* Inertia (``inertia`` > 0): where the nominal is not admissible, the objective also weighs the
  change from the robot's current velocity, ``|v - v_nom|^2 + inertia |v - v_i|^2`` (the
  admissible velocity nearest their weighted mean), so a constraint that switches on moves the
  robot less in one step; an admissible nominal is still taken as it is. Objective only, like
  the side step.
* Gentle acceleration (``gentle_acceleration``, opt-in): the QP is solved twice, with that
  acceleration limit and with ``max_acceleration``; the gentle answer is taken where every
  constraint holds within it. The hard limit is then used only where nothing gentler keeps the
  robot safe; the constraints are the same, only the limit changes.
* Obstacles: a discrete-time control-barrier condition (A. Agrawal, K. Sreenath,
  "Discrete control barrier functions for safety-critical control of discrete systems with
  application to bipedal robot navigation", RSS 2017) on the signed distance, linearised at the
  current position: the SDF may approach the clearance d_o = robot radius + ``obstacle_margin``
  at most at the rate (sdf - d_o) / ``obstacle_time``.

The problem is a 2-D quadratic programme with a handful of constraints. Its optimum has at most
two active constraints, so it is solved exactly and without iteration by enumerating every
candidate that could be optimal -- v_nom, its projection onto each constraint line and limit
circle, every line-line, line-circle and circle-circle intersection (a fixed number, about 150
for the defaults) -- and keeping the best admissible one. When the constraints cannot all hold
(a dense crowd), the choice is lexicographic: first the physical limits, then robots and
obstacles, then humans, each level minimising its largest violation among the candidates left
by the level above, then the distance to v_nom. Robots and obstacles outrank humans because
they are certain (a human's next second is a constant-velocity guess); the limits outrank
everything because a real base cannot exceed them.

Everything is a fixed-shape jnp computation (``lax.top_k`` picks the nearest neighbours, absent
ones are masked): :func:`safe_step` jits and vmaps, and :func:`mrrd_jax.rolling.execute` runs
it at each of the K executed steps inside the compiled rollout and the host rollout alike.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from mrrd_jax.config import SafetyConfig, WorldConfig
from mrrd_jax.world.crowds import Crowd
from mrrd_jax.world.maps import Map, box_sdf, circle_sdf
from mrrd_jax.world.predictors import observed_now

__all__ = ["Observation", "observe_crowd", "orca_half_plane", "safe_step", "safe_velocity", "side_step"]

_EPS = 1e-9
_GENTLE_TOLERANCE = 1e-6  # m/s: a constraint violated by less than this holds (SafetyConfig.gentle_acceleration)
_TOL = 1e-4  # m/s: a constraint violated by less than this counts as met (float32 round-off)
_BIG = 1e6  # m/s: stands in for an invalid candidate's violation
# rad: a human's bearing is turned this much clockwise before its half-plane is built. ORCA has no
# preferred side, and a walker exactly head-on keeps the escape on the cut-off disc (back off)
# forever; turned, the escape slides onto a leg and the robot steps aside to the walker's right
# (2 cm of bearing at 1 m, inside the margin)
_TIE_BREAK = -0.02
_COMING = 0.2  # m/s: a human closing in on the robot faster than this can push it (side_step)


@struct.dataclass
class Observation:
    """What the robot's sensors report about the humans at one step (no future)."""

    positions: jax.Array  # (M, 2) m, human centres now
    velocities: jax.Array  # (M, 2) m/s, finite-difference velocity over the last step (0 if just appeared)
    present: jax.Array  # (M,) bool, human in the scene now


def observe_crowd(positions: jax.Array, present: jax.Array, step, dt: float) -> Observation:
    """The :class:`Observation` at ``step`` of a crowd timeline positions (M, S, 2) / present (M, S).

    What a sensor has: :func:`mrrd_jax.world.predictors.observed_now` (the velocity over the last
    step, 0 for a human who just appeared; at step 0, steps 0 and 1 stand in for the sensor
    history). ``step`` may be traced; past the timeline's end every human is absent.
    """
    now, velocity, here = observed_now(Crowd(positions=positions, present=present), step, dt)
    inside = jnp.asarray(step, jnp.int32) <= present.shape[-1] - 1
    return Observation(positions=now, velocities=velocity, present=here & inside)


def _norm(x: jax.Array) -> jax.Array:
    return jnp.sqrt(jnp.sum(x * x, axis=-1) + _EPS * _EPS)


def _cross(a: jax.Array, b: jax.Array) -> jax.Array:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def orca_half_plane(rel_pos: jax.Array, rel_vel: jax.Array, radius, tau, dt):
    """ORCA's smallest escape ``u`` (..., 2) m/s and outward normal ``n`` (..., 2) for one neighbour.

    rel_pos: (..., 2) m, neighbour minus robot; rel_vel: (..., 2) m/s, robot minus neighbour;
    radius: m, combined radius R; tau: s, look-ahead; dt: s, the step used once already closer
    than R. The admissible velocities are ``v . n >= (v_opt + r u) . n``.
    """
    dist2 = jnp.sum(rel_pos * rel_pos, axis=-1)
    r2 = radius * radius
    # outside: the velocity obstacle is the cone of apex 0 tangent to the disc (p, R), cut off by
    # the disc (p / tau, R / tau); inside: get out within dt
    w_cut = rel_vel - rel_pos / tau
    w_in = rel_vel - rel_pos / dt
    w_cut_len = _norm(w_cut)
    dot = jnp.sum(w_cut * rel_pos, axis=-1)
    on_cutoff = (dot < 0.0) & (dot * dot > r2 * w_cut_len * w_cut_len)
    n_cut = w_cut / w_cut_len[..., None]
    u_cut = (radius / tau - w_cut_len)[..., None] * n_cut
    # legs: unit directions of the two tangents from the apex, the side of p that w lies on
    leg = jnp.sqrt(jnp.maximum(dist2 - r2, 0.0))
    px, py = rel_pos[..., 0], rel_pos[..., 1]
    safe_d2 = jnp.maximum(dist2, _EPS)
    left = _cross(rel_pos, w_cut) > 0.0
    d_left = jnp.stack([px * leg - py * radius, px * radius + py * leg], -1) / safe_d2[..., None]
    d_right = jnp.stack([px * leg + py * radius, -px * radius + py * leg], -1) / safe_d2[..., None]
    d = jnp.where(left[..., None], d_left, d_right)
    n_leg = jnp.where(left[..., None], jnp.stack([-d[..., 1], d[..., 0]], -1), jnp.stack([d[..., 1], -d[..., 0]], -1))
    u_leg = jnp.sum(rel_vel * d, axis=-1)[..., None] * d - rel_vel
    w_in_len = _norm(w_in)
    n_in = w_in / w_in_len[..., None]
    u_in = (radius / dt - w_in_len)[..., None] * n_in
    inside = dist2 <= r2
    u = jnp.where(inside[..., None], u_in, jnp.where(on_cutoff[..., None], u_cut, u_leg))
    n = jnp.where(inside[..., None], n_in, jnp.where(on_cutoff[..., None], n_cut, n_leg))
    return u, n


def _turn(vectors: jax.Array, angle: float) -> jax.Array:
    """vectors (..., 2) rotated by ``angle`` rad (counter-clockwise)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([c * vectors[..., 0] - s * vectors[..., 1], s * vectors[..., 0] + c * vectors[..., 1]], -1)


def _nearest(distances: jax.Array, valid: jax.Array, k: int):
    """Indices (k,) of the k smallest valid distances (M,) and their validity (k,)."""
    m = distances.shape[0]
    if m == 0:
        return jnp.zeros((k,), jnp.int32), jnp.zeros((k,), bool)
    score = jnp.where(valid, -distances, -jnp.inf)
    kk = min(k, m)
    _, idx = jax.lax.top_k(score, kk)
    ok = valid[idx]
    if kk < k:
        idx = jnp.concatenate([idx, jnp.zeros((k - kk,), idx.dtype)])
        ok = jnp.concatenate([ok, jnp.zeros((k - kk,), bool)])
    return idx, ok


def _obstacle_lines(world_map: Map, position: jax.Array, cfg: SafetyConfig, world: WorldConfig, k: int):
    """Barrier lines (n (k, 2), b (k,), valid (k,)) of the k nearest obstacles at ``position`` (2,)."""
    def distances(p):
        return jnp.concatenate([circle_sdf(world_map.circles, p), box_sdf(world_map.boxes, p)])

    real = jnp.concatenate([world_map.circle_mask, world_map.box_mask])
    if real.shape[0] == 0:
        return jnp.zeros((k, 2)), jnp.zeros((k,)), jnp.zeros((k,), bool)
    dist = distances(position)
    grads = jax.jacfwd(distances)(position)  # (Q + P, 2), unit outward normals where defined
    idx, ok = _nearest(dist, real, k)
    g = grads[idx]
    g_len = _norm(g)
    ok = ok & (g_len > 0.5)  # at a circle centre the gradient is 0: no usable direction
    clearance = world.robot_radius + cfg.obstacle_margin
    b = -(dist[idx] - clearance) / cfg.obstacle_time
    return g / g_len[:, None], b, ok


def _candidates(v_nom, lines_n, lines_b, lines_ok, centres, radii):
    """Every point that can be the optimum: (C, 2) velocities and (C,) validity."""
    pts, ok = [v_nom[None]], [jnp.ones((1,), bool)]
    # projections of v_nom onto each line and circle
    gap = lines_b - lines_n @ v_nom
    pts.append(v_nom[None] + gap[:, None] * lines_n)
    ok.append(lines_ok)
    off = v_nom[None] - centres
    pts.append(centres + radii[:, None] * off / _norm(off)[:, None])
    ok.append(jnp.ones((centres.shape[0],), bool))
    # line-line intersections
    n_lines = lines_n.shape[0]
    i, j = jnp.triu_indices(n_lines, 1)
    a, c = lines_n[i], lines_n[j]
    det = _cross(a, c)
    good = jnp.abs(det) > 1e-6
    safe = jnp.where(good, det, 1.0)
    bi, bj = lines_b[i], lines_b[j]
    x = (bi * c[:, 1] - bj * a[:, 1]) / safe
    y = (a[:, 0] * bj - c[:, 0] * bi) / safe
    pts.append(jnp.stack([x, y], -1))
    ok.append(good & lines_ok[i] & lines_ok[j])
    # line-circle intersections (two per pair)
    foot_off = lines_b[:, None] - jnp.einsum("ld,cd->lc", lines_n, centres)  # (L, Cc) signed distance centre -> line
    half2 = radii[None, :] ** 2 - foot_off**2
    meets = half2 >= 0.0
    half = jnp.sqrt(jnp.maximum(half2, 0.0))
    foot = centres[None] + foot_off[..., None] * lines_n[:, None]  # (L, Cc, 2)
    tangent = jnp.stack([-lines_n[:, 1], lines_n[:, 0]], -1)[:, None]  # (L, 1, 2)
    for sign in (1.0, -1.0):
        pts.append((foot + sign * half[..., None] * tangent).reshape(-1, 2))
        ok.append((meets & lines_ok[:, None]).reshape(-1))
    # circle-circle intersections (the two limit circles)
    delta = centres[1] - centres[0]
    dd = _norm(delta)
    along = (radii[0] ** 2 - radii[1] ** 2 + dd**2) / (2.0 * dd)
    h2 = radii[0] ** 2 - along**2
    meet = (h2 >= 0.0) & (dd > 1e-6)
    unit = delta / dd
    base = centres[0] + along * unit
    perp = jnp.stack([-unit[1], unit[0]])
    hh = jnp.sqrt(jnp.maximum(h2, 0.0))
    pts.append(jnp.stack([base + hh * perp, base - hh * perp]))
    ok.append(jnp.stack([meet, meet]))
    return jnp.concatenate(pts), jnp.concatenate(ok)


def _violation(cands, lines_n, lines_b, lines_ok):
    """(C,) largest violation over the valid lines (0 when all hold or none is valid)."""
    short = lines_b[None, :] - cands @ lines_n.T  # (C, L)
    return jnp.max(jnp.where(lines_ok[None, :], jnp.maximum(short, 0.0), 0.0), axis=1, initial=0.0)


def _lexicographic_best(levels, distance, valid):
    """Index of the candidate minimising each level's violation in turn, then the distance."""
    keep = valid
    for level in levels:
        best = jnp.min(jnp.where(keep, level, _BIG))
        keep = keep & (level <= best + _TOL)
    return jnp.argmin(jnp.where(keep, distance, jnp.inf))


def side_step(v_nom, v_now, human_lines, to_human, human_vel, speed):
    """(velocity (2,) m/s, stepped () bool): the nominal, turned into a side step where a human's line
    opposes it.

    human_lines: (n (k, 2), b (k,), valid (k,)) the k nearest humans' half-planes; to_human (k, 2)
    m, their bearings; human_vel (k, 2) m/s, their observed velocities; v_now (2,) m/s, the
    robot's; speed: m/s, the sideways part. The human whose line ``v_nom`` violates most decides.
    Where he walks toward the robot (closing faster than 0.2 m/s: a standing human is waited for
    or planned around, not side-stepped) and the nominal points against that line's normal
    (cosine c < 0; a robot standing or barely moving counts as c = -1), the nominal becomes
    ``(1 + c) v_nom - c (v_along + speed s)``: the robot's velocity along the walker's heading
    kept (v_along) and ``speed`` m/s out of his path (replacing its sideways motion, so it does
    not build up), s the unit vector perpendicular to his heading on the side the robot already
    drifts to relative to him, else the side of his path it is on, exactly on it his right. The
    projection then picks the admissible velocity nearest that: the robot slips out of the
    walker's way (around the front of a neighbour of his if it must) instead of being pushed
    ahead of him at his speed, which is all ORCA's nearest-to-the-plan rule gives against a
    walker who does not yield. A nominal that violates no human line is returned as it is.
    """
    n_h, b_h, ok_h = human_lines
    if n_h.shape[0] == 0:
        return v_nom, jnp.zeros((), bool)
    short = jnp.where(ok_h, b_h - n_h @ v_nom, -jnp.inf)  # (k,) m/s the nominal falls short of each line
    w = jnp.argmax(short)
    speed_nom = _norm(v_nom)
    against = jnp.where(speed_nom > 0.1, jnp.clip(-(n_h[w] @ v_nom) / speed_nom, 0.0, 1.0), 1.0)
    vh = human_vel[w]
    heading = vh / _norm(vh)
    away = -to_human[w] / _norm(to_human[w])  # unit, human -> robot
    coming = vh @ away > _COMING  # he walks toward the robot: a standing or receding human pushes nobody
    left = jnp.stack([-heading[1], heading[0]])
    drift = (v_now - vh) @ left  # m/s, the robot's sideways motion relative to him
    offset = -to_human[w] @ left  # m, the robot's side of his path
    lean = jnp.where(jnp.abs(drift) > 0.1, drift, jnp.where(jnp.abs(offset) > 1e-3, offset, -1.0))
    side = jnp.where(lean > 0, left, -left)
    amount = jnp.where((short[w] > _TOL) & coming, against, 0.0)
    keep = (v_now @ heading) * heading  # the robot's motion along his heading (the backing off), kept
    return (1.0 - amount) * v_nom + amount * (keep + speed * side), amount > 0.0


def safe_velocity(v_nom, v_now, human_lines, robot_lines, obstacle_lines, v_max, a_max, dt):
    """The QP's solution for one robot: (2,) m/s, (3,) the violations (limits, robots+obstacles, humans)
    and () bool, the solution is not v_nom itself.

    *_lines: (n (L, 2) unit, b (L,), valid (L,)) half-planes ``n . v >= b``.
    """
    hard_n = jnp.concatenate([robot_lines[0], obstacle_lines[0]])
    hard_b = jnp.concatenate([robot_lines[1], obstacle_lines[1]])
    hard_ok = jnp.concatenate([robot_lines[2], obstacle_lines[2]])
    all_n = jnp.concatenate([hard_n, human_lines[0]])
    all_b = jnp.concatenate([hard_b, human_lines[1]])
    all_ok = jnp.concatenate([hard_ok, human_lines[2]])
    centres = jnp.stack([jnp.zeros_like(v_now), v_now])
    radii = jnp.stack([jnp.asarray(v_max, v_now.dtype), jnp.asarray(a_max * dt, v_now.dtype)])
    cands, valid = _candidates(v_nom, all_n, all_b, all_ok, centres, radii)
    limits = jnp.maximum(jnp.maximum(_norm(cands) - radii[0], _norm(cands - v_now) - radii[1]), 0.0)
    hard = _violation(cands, hard_n, hard_b, hard_ok)
    human = _violation(cands, *human_lines)
    pick = _lexicographic_best((limits, hard, human), _norm(cands - v_nom), valid)
    return cands[pick], jnp.stack([limits[pick], hard[pick], human[pick]]), pick != 0


def safe_step(positions: jax.Array, velocities: jax.Array, nominal: jax.Array, robot_mask: jax.Array,
              observation: Observation, world_map: Map, cfg: SafetyConfig, world: WorldConfig,
              v_max: float) -> tuple[jax.Array, jax.Array]:
    """Next positions (N, 2) m of every robot, as near ``nominal`` (N, 2) m as safety allows.

    positions: (N, 2) m, the robots now; velocities: (N, 2) m/s, over the last executed step
    (the acceleration limit acts on the change from it); nominal: (N, 2) m, the plan's next
    positions; robot_mask: (N,) bool (padding slots are returned as nominal and are nobody's
    neighbour); observation: the humans now; v_max: m/s, the speed limit.

    Returns (next positions (N, 2) m, violations (N, 3) m/s of the limits, the robot / obstacle
    constraints and the human constraints at the chosen velocity; all 0 when every constraint
    holds).
    """
    dt = world.dt
    v_nom = (nominal - positions) / dt  # (N, 2)
    k_h, k_r = cfg.human_neighbours, cfg.robot_neighbours
    n = positions.shape[0]

    def per_robot(i):
        p, vn, vc = positions[i], v_nom[i], velocities[i]
        # humans: full responsibility; like ORCA, the half-planes are built at the current velocities
        to_h = observation.positions - p  # (M, 2)
        idx, ok = _nearest(_norm(to_h), observation.present, k_h)
        bearing, rel = _turn(to_h[idx], _TIE_BREAK), vc[None] - observation.velocities[idx]
        u, nrm = orca_half_plane(bearing, rel, world.robot_human_distance + cfg.human_margin, cfg.look_ahead, dt)
        human = (nrm, jnp.sum((vc[None] + u) * nrm, -1), ok)
        stepped = jnp.zeros((), bool)
        if cfg.side_step_speed > 0:
            vn, stepped = side_step(vn, vc, human, to_h[idx], observation.velocities[idx], cfg.side_step_speed)
        # robots: half responsibility (each robot runs this layer with the same current velocities)
        to_r = positions - p
        others = robot_mask & (jnp.arange(n) != i)
        if n > 1:
            idx, ok = _nearest(_norm(to_r), others, min(k_r, n - 1))
            u, nrm = orca_half_plane(to_r[idx], vc[None] - velocities[idx],
                                     world.robot_robot_distance + cfg.robot_margin, cfg.look_ahead, dt)
            robots = (nrm, jnp.sum((vc[None] + 0.5 * u) * nrm, -1), ok)
        else:
            robots = (jnp.zeros((0, 2)), jnp.zeros((0,)), jnp.zeros((0,), bool))
        obstacles = _obstacle_lines(world_map, p, cfg, world, cfg.obstacle_neighbours)
        def solve(a_max):
            v, viol, changed = safe_velocity(vn, vc, human, robots, obstacles, v_max, a_max, dt)
            if cfg.inertia > 0:  # an inadmissible nominal: the admissible velocity nearest the blend with v_now
                blend = (vn + cfg.inertia * vc) / (1.0 + cfg.inertia)
                v_in, viol_in, _ = safe_velocity(blend, vc, human, robots, obstacles, v_max, a_max, dt)
                v, viol = jnp.where(changed, v_in, v), jnp.where(changed, viol_in, viol)
            return v, viol, changed

        v, viol, changed = solve(cfg.max_acceleration)
        if cfg.gentle_acceleration is not None:  # the hard limit only where the gentle one cannot keep it safe
            v_g, viol_g, changed_g = solve(cfg.gentle_acceleration)
            gentle = jnp.all(viol_g <= _GENTLE_TOLERANCE)
            v, viol, changed = (jnp.where(gentle, v_g, v), jnp.where(gentle, viol_g, viol),
                                jnp.where(gentle, changed_g, changed))
        return v, viol, changed | stepped  # a side step is a change even where the stepped nominal is admissible

    v, viol, changed = jax.vmap(per_robot)(jnp.arange(n))
    # the nominal itself when it was admissible: exactly the plan's position, no round trip through v
    nxt = jnp.where((robot_mask & changed)[:, None], positions + v * dt, nominal)
    return nxt, jnp.where(robot_mask[:, None], viol, 0.0)
