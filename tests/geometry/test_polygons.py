"""Convex hull, Sutherland–Hodgman clipping and the shoelace area against scipy's ConvexHull and
brute force."""

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from geometry.polygons import clip_to_rectangle, convex_hull, polygon_area


def signed_area(polygon):
    x, y = np.asarray(polygon, dtype=float).T
    return 0.5 * float(np.sum(x * np.roll(y, -1) - y * np.roll(x, -1)))


def brute_force_area(polygon, cells=600):
    """Area of a simple polygon by counting cell centres inside it (even–odd ray casting)."""
    pts = np.asarray(polygon, dtype=float)
    (x0, y0), (x1, y1) = pts.min(0), pts.max(0)
    xs = x0 + (np.arange(cells) + 0.5) * (x1 - x0) / cells
    ys = y0 + (np.arange(cells) + 0.5) * (y1 - y0) / cells
    gx, gy = np.meshgrid(xs, ys)
    inside = np.zeros_like(gx, dtype=bool)
    for (ax, ay), (bx, by) in zip(pts, np.roll(pts, -1, axis=0), strict=True):
        crosses = (ay > gy) != (by > gy)
        with np.errstate(divide="ignore", invalid="ignore"):
            at = ax + (gy - ay) * (bx - ax) / (by - ay)
        inside ^= crosses & (gx < at)
    return inside.mean() * (x1 - x0) * (y1 - y0)


def cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


def convex_intersection_area(polygon, rectangle):
    """Area of the intersection of two convex polygons: the hull of the vertices of each inside the
    other and of the edge crossings (scipy), independent of Sutherland–Hodgman."""

    def inside(point, poly):
        return all(
            cross(b - a, point - a) >= -1e-12
            for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True)
        )

    p, r = np.asarray(polygon, dtype=float), np.asarray(rectangle, dtype=float)
    candidates = [v for v in p if inside(v, r)] + [v for v in r if inside(v, p)]
    for a, b in zip(p, np.roll(p, -1, axis=0), strict=True):
        for c, d in zip(r, np.roll(r, -1, axis=0), strict=True):
            denominator = cross(b - a, d - c)
            if abs(denominator) < 1e-15:
                continue
            t, u = cross(c - a, d - c) / denominator, cross(c - a, b - a) / denominator
            if 0 <= t <= 1 and 0 <= u <= 1:
                candidates.append(a + t * (b - a))
    if len(candidates) < 3:
        return 0.0
    try:
        return ConvexHull(np.asarray(candidates)).volume
    except Exception:  # degenerate (collinear) intersection
        return 0.0


@pytest.mark.parametrize("seed", range(5))
def test_convex_hull_matches_scipy(seed):
    points = np.random.default_rng(seed).normal(size=(40, 2)) * [3.0, 1.0]
    hull = convex_hull(points)
    reference = ConvexHull(points)
    assert {tuple(v) for v in hull} == {tuple(v) for v in points[reference.vertices].tolist()}
    assert signed_area(hull) > 0  # counter-clockwise
    assert polygon_area(hull) == pytest.approx(reference.volume, rel=1e-12)
    # scipy's 2-D vertices are counter-clockwise too: the same cycle up to its start
    start = hull.index(tuple(points[reference.vertices[0]]))
    assert hull[start:] + hull[:start] == [tuple(v) for v in points[reference.vertices].tolist()]


def test_convex_hull_drops_collinear_and_duplicate_points():
    square = [(0, 0), (2, 0), (2, 2), (0, 2)]
    extras = [(1, 0), (2, 1), (1, 2), (0, 1), (1, 1), (0.5, 0.5), (2, 2), (0, 0)]
    hull = convex_hull(np.array(square + extras, dtype=float))
    assert hull == [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)]
    assert convex_hull(np.array([[1.0, 1.0], [0.0, 0.0], [1.0, 1.0]])) == [(0.0, 0.0), (1.0, 1.0)]
    assert convex_hull(np.array([[3.0, 4.0]])) == [(3.0, 4.0)]
    line = convex_hull(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]))
    assert polygon_area(line) == 0.0 and (0.0, 0.0) in line and (3.0, 3.0) in line
    triangle = convex_hull(np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 3.0]]))
    assert len(triangle) == 3 and polygon_area(triangle) == 6.0


@pytest.mark.parametrize("seed", range(8))
def test_clipping_to_a_rectangle_matches_an_independent_intersection(seed):
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(6, 2)) * 3 + rng.uniform(-4, 10, size=2)
    hull = convex_hull(points)
    x0, y0, x1, y1 = -0.5, -0.5, 7.5, 4.5
    clipped = clip_to_rectangle(hull, x0, y0, x1, y1)
    rectangle = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    expected = convex_intersection_area(hull, rectangle)
    assert polygon_area(clipped) == pytest.approx(expected, rel=1e-9, abs=1e-12)
    if clipped:
        vertices = np.asarray(clipped)
        assert (vertices[:, 0] >= x0 - 1e-12).all() and (vertices[:, 0] <= x1 + 1e-12).all()
        assert (vertices[:, 1] >= y0 - 1e-12).all() and (vertices[:, 1] <= y1 + 1e-12).all()
        assert signed_area(clipped) >= 0  # the orientation is kept


def test_clipping_by_hand():
    diamond = [(0.0, -2.0), (2.0, 0.0), (0.0, 2.0), (-2.0, 0.0)]
    # each side of the box cuts one corner off the diamond: area 8 − 4 · 0.25
    assert polygon_area(clip_to_rectangle(diamond, -1.5, -1.5, 1.5, 1.5)) == pytest.approx(7.0)
    # only the right corner is cut (x ≤ 1): 8 − 1
    assert polygon_area(clip_to_rectangle(diamond, -5, -5, 1.0, 5)) == pytest.approx(7.0)
    assert polygon_area(clip_to_rectangle(diamond, -1.0, -5, 5, 5)) == pytest.approx(7.0)
    assert polygon_area(clip_to_rectangle(diamond, -5, -1.0, 5, 5)) == pytest.approx(7.0)
    assert polygon_area(clip_to_rectangle(diamond, -5, -5, 5, 1.0)) == pytest.approx(7.0)
    # one quadrant
    assert polygon_area(clip_to_rectangle(diamond, 0.0, 0.0, 5, 5)) == pytest.approx(2.0)
    assert clip_to_rectangle(diamond, -5, -5, 5, 5) == diamond  # inside: unchanged
    assert clip_to_rectangle(diamond, 3, 3, 5, 5) == []  # apart
    assert clip_to_rectangle(diamond, -5, 2.5, 5, 5) == []
    assert clip_to_rectangle([], 0, 0, 1, 1) == []
    inside_box = clip_to_rectangle([(-1.0, -1.0), (9.0, -1.0), (9.0, 9.0), (-1.0, 9.0)], 0, 0, 2, 3)
    assert sorted(inside_box) == [(0.0, 0.0), (0.0, 3.0), (2.0, 0.0), (2.0, 3.0)]


@pytest.mark.parametrize("seed", range(3))
def test_shoelace_area_matches_scipy_and_brute_force(seed):
    points = np.random.default_rng(seed).uniform(-3, 3, size=(20, 2))
    hull = convex_hull(points)
    assert polygon_area(hull) == pytest.approx(ConvexHull(points).volume, rel=1e-12)
    # either orientation
    assert polygon_area(hull[::-1]) == pytest.approx(polygon_area(hull), rel=1e-12)
    assert polygon_area(hull) == pytest.approx(brute_force_area(hull), rel=0.01)


def test_shoelace_area_of_simple_non_convex_polygons():
    l_shape = [(0, 0), (4, 0), (4, 1), (1, 1), (1, 3), (0, 3)]  # 4·1 + 1·2
    assert polygon_area(l_shape) == 6.0
    assert polygon_area(l_shape) == pytest.approx(brute_force_area(l_shape), rel=0.01)
    star = [
        (np.cos(a) * r, np.sin(a) * r)
        for a, r in zip(np.linspace(0, 2 * np.pi, 10, endpoint=False), [2.0, 0.8] * 5, strict=True)
    ]
    assert polygon_area(star) == pytest.approx(brute_force_area(star), rel=0.01)
    assert polygon_area([]) == 0.0 and polygon_area([(0, 0), (1, 1)]) == 0.0
    assert polygon_area([(0, 0), (2, 0), (0, 3)]) == 3.0
