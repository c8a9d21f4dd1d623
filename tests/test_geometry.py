"""Planar geometry helpers on shapes with known answers."""

import numpy as np
import pytest

from periodic_ds.geometry import (
    angular_backtracking,
    area_centroid,
    loop_phases,
    outward_normals,
    point_to_curve_distance,
    ray_crossings,
    signed_area,
    tangent_turns,
    turns,
    winding_number,
)


def _circle(n=400, r=1.0, c=(0.0, 0.0), loops=1):
    a = np.linspace(0, 2 * np.pi * loops, n * loops, endpoint=False)
    return np.column_stack([c[0] + r * np.cos(a), c[1] + r * np.sin(a)])


def test_area_centroid_and_orientation():
    c = _circle(c=(2.0, -1.0))
    assert abs(signed_area(c) - np.pi) < 1e-3  # inscribed 400-gon
    assert signed_area(c[::-1]) < 0
    np.testing.assert_allclose(area_centroid(c), [2.0, -1.0], atol=1e-9)
    # dense sampling on one side moves the mean but not the area centroid
    a = np.concatenate([np.linspace(0, np.pi, 900, endpoint=False), np.linspace(np.pi, 2 * np.pi, 100, endpoint=False)])
    lopsided = np.column_stack([np.cos(a), np.sin(a)])
    assert lopsided.mean(0)[1] > 0.3
    np.testing.assert_allclose(area_centroid(lopsided), 0.0, atol=5e-3)


def test_winding_number_counts_loops():
    c2 = _circle(loops=2)
    w = winding_number(np.array([[0.0, 0.0], [0.5, 0.2], [3.0, 0.0]]), c2)
    np.testing.assert_allclose(w, [2, 2, 0], atol=1e-9)


def test_outward_normals_of_circle():
    c = _circle()
    v = np.column_stack([-c[:, 1], c[:, 0]])  # counter-clockwise
    np.testing.assert_allclose(outward_normals(v, +1.0), c, atol=1e-12)
    np.testing.assert_allclose(outward_normals(-v, -1.0), c, atol=1e-12)


def test_point_to_curve_distance_concentric():
    c = _circle(n=2000)
    pts = _circle(n=50, r=1.5)
    np.testing.assert_allclose(point_to_curve_distance(pts, c), 0.5, atol=1e-5)
    np.testing.assert_allclose(point_to_curve_distance(np.zeros((1, 2)), c), 1.0, atol=1e-5)


def test_backtracking_zero_for_star_shaped_positive_otherwise():
    c = _circle()
    assert angular_backtracking(np.array([[0.0, 0.0], [0.5, 0.5]]), c).max() < 1e-12
    # a C shape: not star-shaped about a point in its opening
    a = np.linspace(0.3, 2 * np.pi - 0.3, 300)
    outer = np.column_stack([np.cos(a), np.sin(a)])
    inner = 0.6 * outer[::-1]
    cshape = np.concatenate([outer, inner])
    assert angular_backtracking(np.array([[0.8, 0.0]]), cshape)[0] > 0.1


def test_ray_crossings():
    c = _circle()
    before, beyond = ray_crossings(np.zeros(2), np.array([[0.5, 0.0], [2.0, 0.1], [0.0, -0.2]]), c)
    np.testing.assert_array_equal(before, [0, 1, 0])
    np.testing.assert_array_equal(beyond, [1, 0, 1])


def test_turns_counts_the_loops_about_the_area_centroid():
    assert abs(turns(_circle(c=(3.0, 1.0))) - 1.0) < 1e-9
    assert abs(turns(_circle(loops=3)) - 3.0) < 1e-9
    assert abs(turns(_circle(loops=2)[::-1]) - 2.0) < 1e-9  # clockwise counts the same


def test_loop_phases_on_a_regular_polygon():
    """Vertex k of a regular n-gon is at arc length k/n of the perimeter: phase 2πk/n, for any scale and offset."""
    n = 40
    poly = _circle(n, r=3.0, c=(1.0, -2.0))
    k = np.arange(n)
    np.testing.assert_allclose(loop_phases(poly, poly), 2 * np.pi * k / n, rtol=0, atol=1e-12)
    # a point pushed radially out from a side's midpoint projects onto that midpoint: phase 2π(k + ½)/n
    mid = 0.5 * (poly + np.roll(poly, -1, axis=0))
    out = (mid - [1.0, -2.0]) * 1.2 + [1.0, -2.0]
    np.testing.assert_allclose(loop_phases(out, poly), 2 * np.pi * (k + 0.5) / n, rtol=0, atol=1e-12)


def test_loop_phases_decrease_along_a_clockwise_loop():
    n = 40
    cw = _circle(n)[::-1].copy()  # clockwise, starting at angle 2π(n−1)/n
    np.testing.assert_allclose(loop_phases(cw, cw), -2 * np.pi * np.arange(n) / n, rtol=0, atol=1e-12)


def test_loop_phases_rejects_a_loop_that_is_not_one():
    with pytest.raises(ValueError, match="at least 3 points"):
        loop_phases(np.zeros((4, 2)), np.zeros((2, 2)))


def test_tangent_turns_counts_laps_of_any_shape():
    assert tangent_turns(_circle()) == 1 and tangent_turns(_circle()[::-1]) == -1
    assert tangent_turns(_circle(loops=3)) == 3
    # a crescent (a band bent past a half ring): its area centroid is outside it, so turns() sees no loop
    a = np.linspace(-0.3, np.pi + 0.3, 200)
    outer = np.c_[np.cos(a), np.sin(a)]
    crescent = np.vstack([outer, 0.8 * outer[::-1]])
    assert turns(crescent) < 0.5 and tangent_turns(crescent) == 1
    assert tangent_turns(np.vstack([crescent, crescent])) == 2
