"""Procedural cabinets, in the raw frame of :mod:`shapes.furniture_parts` (metres, floor ``y = 0``,
+Y up).

A cabinet is a body box with a top slab, standing on a recessed plinth or on four short legs. Its
front (at -Z) is divided into a grid of door and/or drawer fronts: thin boxes sunk ``OVERLAP`` into
the body and standing proud of it, separated by small gaps, each with a bar or knob handle
protruding further to -Z. Handles are the frontmost parts: the top's overhang is smaller than the
fronts' projection.
"""

from __future__ import annotations

import math

import numpy as np

from shapes.furniture_parts import (
    LEG_PROFILES,
    OVERLAP,
    SYM_NONE,
    choice,
    corner_legs,
    integer,
    uniform,
)
from shapes.primitives import Primitive, axis_rotation, box, cylinder

_HANDLE_AXIS_TO_MINUS_Z = axis_rotation((1.0, 0.0, 0.0), -math.pi / 2.0)


def sample(rng: np.random.Generator) -> dict:
    """Draw the parameters of one cabinet (lengths in metres)."""
    p = {
        "width": uniform(rng, 0.4, 1.6),
        "height": uniform(rng, 0.45, 2.0),
        "depth": uniform(rng, 0.3, 0.65),
        "top_thickness": uniform(rng, 0.015, 0.04),
        "top_overhang": uniform(rng, 0.0, 0.01),
        "support": choice(rng, ("plinth", "legs")),
    }
    if p["support"] == "plinth":
        p["base_height"] = uniform(rng, 0.04, 0.12)
        p["plinth_inset"] = uniform(rng, 0.01, 0.06)
    else:
        p["base_height"] = uniform(rng, 0.08, 0.25)
        p["leg_profile"] = choice(rng, LEG_PROFILES)
        p["leg_thickness"] = uniform(rng, 0.012, 0.03)
    p["front"] = choice(rng, ("doors", "drawers", "doors_and_drawers"))
    p["columns"] = integer(rng, 1, max(1, min(3, int(p["width"] / 0.35))))
    body_height = p["height"] - p["base_height"] - p["top_thickness"]
    if p["front"] == "drawers":
        p["drawer_rows"] = integer(rng, 1, max(1, min(5, int(body_height / 0.1))))
    elif p["front"] == "doors_and_drawers":
        p["drawer_rows"] = integer(rng, 1, max(1, min(2, int(body_height / 0.3))))
        p["drawer_height"] = uniform(rng, 0.1, 0.25)
    if p["columns"] % 2 == 1 and p["front"] != "drawers":
        p["hinge"] = choice(rng, ("left", "right"))
    p["front_thickness"] = uniform(rng, 0.016, 0.025)
    p["front_gap"] = uniform(rng, 0.003, 0.008)
    p["handle"] = choice(rng, ("bar", "knob"))
    p["handle_depth"] = uniform(rng, 0.02, 0.04)
    p["handle_thickness"] = uniform(rng, 0.006, 0.012)
    if p["handle"] == "bar":
        p["handle_length"] = uniform(rng, 0.08, 0.3)
    return p


def symmetry(p: dict) -> str:
    """Cabinets have fronts and handles on one side only: no turn about +Y maps one onto itself."""
    return SYM_NONE


def build(p: dict) -> list[Primitive]:
    """The cabinet's parts in the raw frame."""
    half_w, half_d = p["width"] / 2.0, p["depth"] / 2.0
    base, body_top = p["base_height"], p["height"] - p["top_thickness"]
    body = box(
        (half_w, (body_top - base) / 2.0, half_d), (0.0, (body_top + base) / 2.0, 0.0), part="body"
    )
    overhang = p["top_overhang"]
    top = box(
        (half_w + overhang, p["top_thickness"] / 2.0 + OVERLAP / 2.0, half_d + overhang),
        (0.0, (body_top + p["height"] - OVERLAP) / 2.0, 0.0),
        part="top",
    )
    return [body, top, *_support(p), *_fronts(p)]


def _support(p: dict) -> list[Primitive]:
    """A plinth recessed from the body's sides, or four legs under the body's corners."""
    half_w, half_d, base = p["width"] / 2.0, p["depth"] / 2.0, p["base_height"]
    if p["support"] == "plinth":
        inset = p["plinth_inset"]
        half = (base + OVERLAP) / 2.0
        return [box((half_w - inset, half, half_d - inset), (0.0, half, 0.0), part="plinth")]
    inset = p["leg_thickness"] + 0.01
    return corner_legs(
        p["leg_profile"], half_w - inset, half_d - inset, base + OVERLAP, p["leg_thickness"]
    )


def _fronts(p: dict) -> list[Primitive]:
    """Door and drawer fronts on the body's -Z face, each with its handle.

    The front face is split into ``columns`` equal columns; drawers (if any) fill ``drawer_rows``
    rows of ``drawer_height`` from the top down (all of the height for ``"drawers"``) and doors fill
    the rest.
    """
    gap, columns = p["front_gap"], p["columns"]
    left, right = -p["width"] / 2.0 + gap, p["width"] / 2.0 - gap
    bottom, top = p["base_height"] + gap, p["height"] - p["top_thickness"] - gap
    rows = p.get("drawer_rows", 0)
    if p["front"] == "drawers":
        edges = list(np.linspace(top, bottom, rows + 1))
    else:
        drawer_height = min(p.get("drawer_height", 0.0), 0.5 * (top - bottom) / max(rows, 1))
        edges = [top - k * drawer_height for k in range(rows + 1)] + [bottom]
    kinds = ["drawer"] * rows + (["door"] if p["front"] != "drawers" else [])
    xs = np.linspace(left, right, columns + 1)
    parts = []
    for kind, (y1, y0) in zip(kinds, zip(edges[:-1], edges[1:], strict=True), strict=True):
        for column, (x0, x1) in enumerate(zip(xs[:-1], xs[1:], strict=True)):
            parts += _front(
                p,
                kind,
                (x0 + gap / 2.0, x1 - gap / 2.0),
                (y0 + gap / 2.0, y1 - gap / 2.0),
                _handle_side(p, column) if kind == "door" else 0,
            )
    return parts


def _handle_side(p: dict, column: int) -> int:
    """Where a door's handle goes: -1 at its left (-X) edge, +1 at its right edge.

    Doors open from the middle of the cabinet, so the handle sits at the edge nearer the middle; the
    middle door of an odd number of columns opens on the side opposite its ``hinge``.
    """
    middle = (p["columns"] - 1) / 2.0
    if column == middle:
        return 1 if p["hinge"] == "left" else -1
    return 1 if column < middle else -1


def _front(
    p: dict, kind: str, x: tuple[float, float], y: tuple[float, float], side: int
) -> list[Primitive]:
    """One front spanning ``x`` and ``y``, and its handle: centred on a drawer, at edge ``side`` of
    a door."""
    half_t = p["front_thickness"] / 2.0
    face_z = -p["depth"] / 2.0 + OVERLAP - p["front_thickness"]
    front = box(
        ((x[1] - x[0]) / 2.0, (y[1] - y[0]) / 2.0, half_t),
        ((x[0] + x[1]) / 2.0, (y[0] + y[1]) / 2.0, face_z + half_t),
        part=kind,
    )
    handle_y = (y[0] + y[1]) / 2.0
    margin = 0.04 + p["handle_thickness"]
    handle_x = (x[0] + x[1]) / 2.0 if side == 0 else (x[1] - margin if side > 0 else x[0] + margin)
    half_depth = (p["handle_depth"] + OVERLAP) / 2.0
    centre = (handle_x, handle_y, face_z - p["handle_depth"] + half_depth)
    if p["handle"] == "knob":
        return [
            front,
            cylinder(
                2.0 * p["handle_thickness"],
                half_depth,
                centre,
                _HANDLE_AXIS_TO_MINUS_Z,
                part="handle",
            ),
        ]
    long_side = min(p["handle_length"], 0.6 * (x[1] - x[0] if side == 0 else y[1] - y[0])) / 2.0
    half_extents = (long_side, p["handle_thickness"], half_depth)
    if side != 0:
        half_extents = (p["handle_thickness"], long_side, half_depth)
    return [front, box(half_extents, centre, part="handle")]
