"""Tests for mrrd_jax.world.maps: built-in maps, JSON loading, validation, analytic SDF."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mrrd_jax.world.maps import (
    BOX_CAPACITY,
    CIRCLE_CAPACITY,
    MAP_NAMES,
    NO_OBSTACLE_DISTANCE,
    Map,
    MapError,
    capacity_for,
    get_map,
    inside_bounds,
    make_map,
    safe_norm,
    sdf,
)

ATOL = 1e-5
ROOT = Path(__file__).resolve().parents[1]


def num_obstacles(m) -> int:
    """Real circles plus boxes of a map."""
    return int(np.sum(np.asarray(m.circle_mask)) + np.sum(np.asarray(m.box_mask)))


def _sdf(m, *points):
    return np.asarray(sdf(m, jnp.asarray(points, jnp.float32)))


# ------------------------------------------------------------------ built-in maps


def test_map_names_and_counts():
    assert MAP_NAMES == ("empty", "simple", "spheres", "spheres_sparse")
    counts = {name: int(num_obstacles(get_map(name))) for name in MAP_NAMES}
    assert counts == {"empty": 0, "simple": 2, "spheres": 15, "spheres_sparse": 7}


@pytest.mark.parametrize("name", MAP_NAMES)
def test_builtin_maps_share_shapes_and_bounds(name):
    m = get_map(name)
    assert m.circles.shape == (CIRCLE_CAPACITY, 3) and m.circles.dtype == jnp.float32
    assert m.circle_mask.shape == (CIRCLE_CAPACITY,) and m.circle_mask.dtype == jnp.bool_
    assert m.boxes.shape == (BOX_CAPACITY, 4)
    assert m.box_mask.shape == (BOX_CAPACITY,)
    np.testing.assert_array_equal(m.bounds, [-10.0, -10.0, 10.0, 10.0])
    assert not bool(jnp.any(m.box_mask))


def test_sdf_spheres_known_points():
    m = get_map("spheres")
    np.testing.assert_allclose(_sdf(m, (8.0, -3.0), (8.0, -2.0), (8.0, -2.5)), [-0.5, 0.5, 0.0], atol=ATOL)
    # (-9, -2) r 1.0: 3 m to its right -> 2 m
    np.testing.assert_allclose(_sdf(m, (-6.0, -2.0)), [2.0], atol=ATOL)
    # (0, 0): nearest is (-3, 0) r 0.75 -> 2.25 m
    np.testing.assert_allclose(_sdf(m, (0.0, 0.0)), [2.25], atol=ATOL)


def test_sdf_sparse_is_first_seven():
    sparse, full = get_map("spheres_sparse"), get_map("spheres")
    # (9, 2) r 0.7 is the 7th circle: in both
    np.testing.assert_allclose(_sdf(sparse, (9.0, 2.0)), [-0.7], atol=ATOL)
    # (-8, -8) r 0.8 is the 15th: only in the full map
    np.testing.assert_allclose(_sdf(full, (-8.0, -8.0)), [-0.8], atol=ATOL)
    assert _sdf(sparse, (-8.0, -8.0))[0] > 1.0


def test_sdf_simple_and_empty():
    simple = get_map("simple")
    np.testing.assert_allclose(_sdf(simple, (-5.0, 0.0), (5.0, 2.0), (0.0, 0.0)), [-0.9, 1.1, 4.1], atol=ATOL)
    empty = _sdf(get_map("empty"), (0.0, 0.0), (9.0, -9.0))
    np.testing.assert_array_equal(empty, [NO_OBSTACLE_DISTANCE, NO_OBSTACLE_DISTANCE])
    assert np.all(np.isfinite(empty))


def test_sdf_batch_shapes():
    m = get_map("spheres")
    pts = jnp.zeros((3, 5, 2))
    assert sdf(m, pts).shape == (3, 5)
    assert sdf(m, jnp.zeros(2)).shape == ()


# ------------------------------------------------------------------ boxes


def test_box_sdf_inside_outside_corner():
    m = make_map(boxes=[[1.0, 2.0, 1.0, 0.5]])  # x in [0, 2], y in [1.5, 2.5]
    got = _sdf(
        m,
        (1.0, 2.0),  # centre: -min(hw, hh) = -0.5
        (1.8, 2.0),  # inside near the right edge: -0.2
        (3.0, 2.0),  # 1 m right of the edge
        (1.0, 0.5),  # 1 m below
        (5.0, 5.5),  # corner (2, 2.5): offset (3, 3)
        (2.0, 2.5),  # exactly on the corner
    )
    np.testing.assert_allclose(got, [-0.5, -0.2, 1.0, 1.0, 3.0 * np.sqrt(2.0), 0.0], atol=ATOL)


def test_circles_and_boxes_combine_by_min():
    m = make_map(circles=[[0.0, 0.0, 1.0]], boxes=[[4.0, 0.0, 1.0, 1.0]])
    np.testing.assert_allclose(_sdf(m, (2.0, 0.0), (1.5, 0.0), (2.8, 0.0)), [1.0, 0.5, 0.2], atol=ATOL)


# ------------------------------------------------------------------ gradients


@pytest.mark.parametrize(
    "point",
    [(8.0, -3.0), (8.0, -2.5), (0.0, 0.0), (4.0, 0.0), (5.0, 0.0), (3.0, 1.0)],
    ids=["circle-centre", "circle-surface", "free", "box-centre", "box-edge", "box-corner"],
)
def test_sdf_gradient_finite(point):
    m = make_map(circles=list(get_map("spheres").circles[:15].tolist()), boxes=[[4.0, 0.0, 1.0, 1.0]])
    g = jax.grad(lambda p: sdf(m, p))(jnp.asarray(point, jnp.float32))
    assert np.all(np.isfinite(np.asarray(g)))


def test_sdf_gradient_is_unit_outward_outside():
    m = get_map("spheres")
    g = jax.grad(lambda p: sdf(m, p))(jnp.asarray([8.0, -2.0]))
    np.testing.assert_allclose(g, [0.0, 1.0], atol=1e-5)
    empty_grad = jax.grad(lambda p: sdf(get_map("empty"), p))(jnp.asarray([1.0, 1.0]))
    np.testing.assert_array_equal(empty_grad, [0.0, 0.0])


def test_safe_norm_value_and_grad_at_zero():
    np.testing.assert_allclose(safe_norm(jnp.asarray([3.0, 4.0])), 5.0, rtol=1e-6)
    g = jax.grad(safe_norm)(jnp.zeros(2))
    np.testing.assert_array_equal(g, [0.0, 0.0])
    assert float(safe_norm(jnp.zeros(2))) <= 1e-6


# ------------------------------------------------------------------ bounds


def test_inside_bounds():
    m = get_map("empty")
    pts = jnp.asarray([[0.0, 0.0], [10.0, -10.0], [10.1, 0.0], [9.8, 0.0]])
    np.testing.assert_array_equal(inside_bounds(m, pts), [True, True, False, True])
    np.testing.assert_array_equal(inside_bounds(m, pts, margin=0.5), [True, False, False, False])


# ------------------------------------------------------------------ jit / vmap over stacked maps


def test_maps_stack_and_vmap():
    maps = [get_map(name) for name in MAP_NAMES]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *maps)
    point = jnp.asarray([8.0, -3.0])
    got = jax.jit(jax.vmap(lambda m: sdf(m, point)))(stacked)
    np.testing.assert_allclose(got[1:3], [np.hypot(3.0, 3.0) - 0.9, -0.5], atol=ATOL)
    assert float(got[0]) == NO_OBSTACLE_DISTANCE
    assert isinstance(stacked, Map)


# ------------------------------------------------------------------ validation


def test_unknown_name_lists_valid_names():
    with pytest.raises(MapError, match=r"unknown map 'forest'.*empty, simple, spheres, spheres_sparse"):
        get_map("forest")


def test_make_map_bad_radius():
    with pytest.raises(MapError, match=r"circles: radius must be > 0, row 1 has r=-0.5"):
        make_map(circles=[[0, 0, 1], [1, 1, -0.5]])


def test_make_map_bad_box_extent():
    with pytest.raises(MapError, match=r"boxes: half extents must be > 0"):
        make_map(boxes=[[0, 0, 0.0, 1.0]])


def test_make_map_too_many_circles():
    circles = [[float(i) - 8.0, 0.0, 0.1] for i in range(CIRCLE_CAPACITY + 1)]
    with pytest.raises(MapError, match=r"circles: 17 entries exceed the capacity of 16"):
        make_map(circles=circles)
    m = make_map(circles=circles, circle_capacity=32)
    assert m.circles.shape == (32, 3) and int(num_obstacles(m)) == 17


def test_make_map_bad_shapes_and_values():
    with pytest.raises(MapError, match=r"circles: expected shape \(K, 3\)"):
        make_map(circles=[[0, 0]])
    with pytest.raises(MapError, match=r"circles: row 0 has a non-finite value"):
        make_map(circles=[[np.nan, 0, 1]])
    with pytest.raises(MapError, match=r"boxes: expected shape \(K, 4\)"):
        make_map(boxes=[1, 2, 3, 4])
    with pytest.raises(MapError, match=r"bounds: need xmin < xmax"):
        make_map(bounds=(1, 0, 0, 1))
    with pytest.raises(MapError, match=r"bounds: expected 4 numbers"):
        make_map(bounds=(0, 0, 1))
    with pytest.raises(MapError, match=r"circles: expected a list"):
        make_map(circles=[[0, 0, 1], [1, 2]])


# ------------------------------------------------------------------ JSON files


def _write(tmp_path, data, name="m.json"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def test_json_map_roundtrip(tmp_path):
    path = _write(
        tmp_path,
        {"bounds": [-5, -5, 5, 5], "circles": [[1, 1, 0.5]], "boxes": [[-2, -2, 0.5, 1.0]], "name": "mine"},
    )
    for arg in (path, str(path)):
        m = get_map(arg)
        np.testing.assert_array_equal(m.bounds, [-5, -5, 5, 5])
        np.testing.assert_allclose(_sdf(m, (1.0, 1.0), (-2.0, -2.0)), [-0.5, -0.5], atol=ATOL)
        assert int(num_obstacles(m)) == 2


def test_json_map_of_any_size_gets_a_bucketed_capacity(tmp_path):
    # files used to stop at 16 circles; now 16 -> 32 -> 64 slots (boxes 4 -> 8), few shapes to compile
    assert [capacity_for(k, 16) for k in (0, 16, 17, 32, 33, 100)] == [16, 16, 32, 32, 64, 128]
    many = get_map(_write(tmp_path, {"circles": [[i - 8.0, 0, 0.1] for i in range(20)],
                                      "boxes": [[i - 8.0, 5, 0.2, 0.2] for i in range(5)]}, "many.json"))
    assert many.circles.shape == (32, 3) and int(np.sum(many.circle_mask)) == 20
    assert many.boxes.shape == (8, 4) and int(np.sum(many.box_mask)) == 5
    assert float(sdf(many, jnp.array([[19 - 8.0, 0.0]]))[0]) == pytest.approx(-0.1, abs=1e-5)  # the 20th circle counts
    example = get_map(ROOT / "docs" / "maps" / "thirty_circles.json")  # the README's example file
    assert example.circles.shape == (32, 3) and int(np.sum(example.circle_mask)) == 30


def test_json_map_defaults(tmp_path):
    m = get_map(_write(tmp_path, {}))
    assert int(num_obstacles(m)) == 0
    np.testing.assert_array_equal(m.bounds, [-10, -10, 10, 10])


def test_json_map_errors_name_file_and_field(tmp_path):
    bad_json = _write(tmp_path, "{not json", "broken.json")
    with pytest.raises(MapError, match=r"broken\.json: not valid JSON"):
        get_map(bad_json)
    bad_radius = _write(tmp_path, {"circles": [[0, 0, 0]]}, "radius.json")
    with pytest.raises(MapError, match=r"radius\.json: circles: radius must be > 0"):
        get_map(bad_radius)
    bad_bounds = _write(tmp_path, {"bounds": [0, 0, 1]}, "bounds.json")
    with pytest.raises(MapError, match=r"bounds\.json: bounds: expected 4 numbers"):
        get_map(bad_bounds)
    bad_key = _write(tmp_path, {"circle": [[0, 0, 1]]}, "key.json")
    with pytest.raises(MapError, match=r"key\.json: unknown field\(s\) \['circle'\]"):
        get_map(bad_key)
    not_list = _write(tmp_path, {"boxes": {"a": 1}}, "boxes.json")
    with pytest.raises(MapError, match=r"boxes\.json: boxes: expected a list"):
        get_map(not_list)
    top_level = _write(tmp_path, "[1, 2]", "list.json")
    with pytest.raises(MapError, match=r"list\.json: expected a JSON object"):
        get_map(top_level)
    with pytest.raises(MapError, match=r"missing\.json: map file not found"):
        get_map(tmp_path / "missing.json")
