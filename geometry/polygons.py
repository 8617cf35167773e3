"""Convex polygons in the image plane: the convex hull of points, clipping to a rectangle, area.

Used by the trajectory sampler to bound an object's image area by its projected bounding box.
"""

from __future__ import annotations

import numpy as np


def convex_hull(points: np.ndarray) -> list[tuple[float, float]]:
    """Counter-clockwise hull (Andrew's monotone chain) of (N, 2) points, as a list of (x, y)
    vertices; collinear points are dropped, fewer than 3 distinct points are returned as they
    are."""
    pts = sorted(set(map(tuple, points.tolist())))
    if len(pts) <= 2:
        return pts

    def half(sequence):
        chain = []
        for p in sequence:
            while (
                len(chain) >= 2
                and (
                    (chain[-1][0] - chain[-2][0]) * (p[1] - chain[-2][1])
                    - (chain[-1][1] - chain[-2][1]) * (p[0] - chain[-2][0])
                )
                <= 0
            ):
                chain.pop()
            chain.append(p)
        return chain

    return half(pts)[:-1] + half(pts[::-1])[:-1]


def clip_to_rectangle(polygon, x0: float, y0: float, x1: float, y1: float):
    """Sutherland–Hodgman clipping of a convex polygon (a list of (x, y) vertices) to ``[x0, x1] ×
    [y0, y1]``; an empty list when they do not overlap."""
    for axis, bound, keep_below in ((0, x0, False), (0, x1, True), (1, y0, False), (1, y1, True)):

        def inside(p, axis=axis, bound=bound, keep_below=keep_below):
            return p[axis] <= bound if keep_below else p[axis] >= bound

        clipped = []
        for i, current in enumerate(polygon):
            previous = polygon[i - 1]
            if inside(current) != inside(previous):
                t = (bound - previous[axis]) / (current[axis] - previous[axis])
                clipped.append(
                    (
                        previous[0] + t * (current[0] - previous[0]),
                        previous[1] + t * (current[1] - previous[1]),
                    )
                )
            if inside(current):
                clipped.append(current)
        polygon = clipped
        if not polygon:
            break
    return polygon


def polygon_area(polygon) -> float:
    """Area of a simple polygon (shoelace formula); 0 for fewer than 3 vertices."""
    if len(polygon) < 3:
        return 0.0
    x, y = np.asarray(polygon).T
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
