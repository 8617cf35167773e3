"""Procedural chairs, in the raw frame of :mod:`shapes.furniture_parts` (metres, floor ``y = 0``, +Y
up).

The sitter faces -Z: the seat's front edge is at -Z and the back rises from the seat's +Z edge. The
seat is a box; the legs are four corner legs (straight or splayed, round or square) or a pedestal (a
central column on a star base with pads or on a disc); the back is a solid panel or a frame of two
posts, a top rail and vertical slats, tilted backwards about the seat's rear edge; optional armrests
run from the back to front posts on the seat.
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
    star_base,
    uniform,
)
from shapes.primitives import Primitive, axis_rotation, box, cylinder

_STAR_SPOKE_HALF_WIDTH = 0.02
_STAR_SPOKE_HALF_HEIGHT = 0.015
_STAR_FOOT_RADIUS = 0.022


def sample(rng: np.random.Generator) -> dict:
    """Draw the parameters of one chair (lengths in metres, angles in degrees)."""
    p = {
        "seat_width": uniform(rng, 0.40, 0.62),
        "seat_depth": uniform(rng, 0.38, 0.56),
        "seat_height": uniform(rng, 0.38, 0.52),
        "seat_thickness": uniform(rng, 0.03, 0.08),
        "legs": choice(rng, ("straight", "splayed", "pedestal")),
    }
    if p["legs"] == "pedestal":
        p["column_radius"] = uniform(rng, 0.02, 0.045)
        p["base"] = choice(rng, ("star", "disc"))
        if p["base"] == "star":
            p["spokes"] = integer(rng, 4, 6)
            p["base_radius"] = uniform(rng, 0.24, 0.34)
            p["base_lift"] = uniform(rng, 0.03, 0.07)
        else:
            p["base_radius"] = uniform(rng, 0.18, 0.28)
            p["base_thickness"] = uniform(rng, 0.015, 0.04)
    else:
        p["leg_profile"] = choice(rng, LEG_PROFILES)
        p["leg_thickness"] = uniform(rng, 0.012, 0.028)
        p["leg_inset"] = uniform(rng, 0.0, 0.04)
        if p["legs"] == "splayed":
            p["leg_splay_deg"] = uniform(rng, 4.0, 14.0)
    p["back"] = choice(rng, ("solid", "slatted"))
    p["back_height"] = uniform(rng, 0.28, 0.60)
    p["back_thickness"] = uniform(rng, 0.02, 0.05)
    p["back_tilt_deg"] = uniform(rng, 0.0, 16.0)
    if p["back"] == "slatted":
        p["slats"] = integer(rng, 2, 6)
        p["post_width"] = uniform(rng, 0.025, 0.05)
        p["rail_height"] = uniform(rng, 0.05, 0.12)
    p["arms"] = choice(rng, ("none", "armrests"))
    if p["arms"] == "armrests":
        p["arm_height"] = uniform(rng, 0.14, 0.75 * p["back_height"])
        p["arm_width"] = uniform(rng, 0.03, 0.07)
        p["arm_thickness"] = uniform(rng, 0.02, 0.04)
    return p


def symmetry(p: dict) -> str:
    """Chairs have a front and a back: no rotation about +Y maps one onto itself."""
    return SYM_NONE


def build(p: dict) -> list[Primitive]:
    """The chair's parts in the raw frame."""
    width, depth, height, thickness = (
        p["seat_width"],
        p["seat_depth"],
        p["seat_height"],
        p["seat_thickness"],
    )
    seat = box(
        (width / 2.0, thickness / 2.0, depth / 2.0),
        (0.0, height - thickness / 2.0, 0.0),
        part="seat",
    )
    return [seat, *_legs(p), *_back(p), *_arms(p)]


def _legs(p: dict) -> list[Primitive]:
    """Corner legs or a pedestal reaching from the floor into the seat's middle plane."""
    top_y = p["seat_height"] - p["seat_thickness"] / 2.0
    if p["legs"] != "pedestal":
        inset = p["leg_inset"] + p["leg_thickness"]
        splay = math.radians(p.get("leg_splay_deg", 0.0))
        return corner_legs(
            p["leg_profile"],
            p["seat_width"] / 2.0 - inset,
            p["seat_depth"] / 2.0 - inset,
            top_y,
            p["leg_thickness"],
            splay,
        )
    if p["base"] == "star":
        base = star_base(
            p["spokes"],
            p["base_radius"],
            _STAR_SPOKE_HALF_WIDTH,
            _STAR_SPOKE_HALF_HEIGHT,
            p["base_lift"],
            _STAR_FOOT_RADIUS,
        )
        column_bottom = p["base_lift"]
    else:
        half = p["base_thickness"] / 2.0
        base = [cylinder(p["base_radius"], half, (0.0, half, 0.0), part="base")]
        column_bottom = half
    column = cylinder(
        p["column_radius"],
        (top_y - column_bottom) / 2.0,
        (0.0, (top_y + column_bottom) / 2.0, 0.0),
        part="column",
    )
    return [*base, column]


def _back_frame(p: dict) -> tuple[np.ndarray, np.ndarray]:
    """(3, 3) rotation and (3,) origin of the back's local frame.

    Local +Y runs up the back, local -Z faces the sitter; the origin is on the back's lower edge
    line, centred, in the seat's middle plane at the seat's rear. The back is tilted backwards (its
    top moves to +Z) by ``back_tilt_deg`` about the local X axis through the origin.
    """
    rotation = axis_rotation((1.0, 0.0, 0.0), math.radians(p["back_tilt_deg"]))
    y = p["seat_height"] - p["seat_thickness"] / 2.0
    origin = np.array([0.0, y, (p["seat_depth"] - p["back_thickness"]) / 2.0])
    return rotation, origin


def _back(p: dict) -> list[Primitive]:
    """A solid panel, or two posts, a top rail and slats, reaching down into the seat."""
    half_width, half_thickness = p["seat_width"] / 2.0, p["back_thickness"] / 2.0
    length = p["back_height"] + p["seat_thickness"] / 2.0
    if p["back"] == "solid":
        local = [
            box((half_width, length / 2.0, half_thickness), (0.0, length / 2.0, 0.0), part="back")
        ]
    else:
        post_half, rail_half = p["post_width"] / 2.0, p["rail_height"] / 2.0
        post = box(
            (post_half, length / 2.0, half_thickness),
            (half_width - post_half, length / 2.0, 0.0),
            part="back",
        )
        rail = box(
            (half_width, rail_half, half_thickness), (0.0, length - rail_half, 0.0), part="back"
        )
        # Slats and gaps of equal width alternate between the posts, with a gap next to each post.
        inner = 2.0 * (half_width - p["post_width"])
        gap = inner / (2 * p["slats"] + 1)
        slat_top = length - rail_half
        local = [post, post.mirrored(0), rail] + [
            box(
                (gap / 2.0, slat_top / 2.0, half_thickness / 1.5),
                (-inner / 2.0 + (2 * k + 1.5) * gap, slat_top / 2.0, 0.0),
                part="back",
            )
            for k in range(p["slats"])
        ]
    rotation, origin = _back_frame(p)
    return [part.transformed(rotation, origin) for part in local]


def _arms(p: dict) -> list[Primitive]:
    """Left and right armrests reaching back into the back, each carried by a post standing on the
    seat."""
    if p["arms"] == "none":
        return []
    arm_half_width, arm_half_thickness = p["arm_width"] / 2.0, p["arm_thickness"] / 2.0
    x = p["seat_width"] / 2.0 - arm_half_width
    bottom = p["seat_height"] + p["arm_height"]
    rotation, origin = _back_frame(p)
    # The armrest ends on the back's middle surface, where it crosses the armrest's height.
    rear = origin[2] + (bottom - origin[1]) * math.tan(math.radians(p["back_tilt_deg"]))
    front = -p["seat_depth"] / 2.0 + OVERLAP
    arm = box(
        (arm_half_width, arm_half_thickness, (rear - front) / 2.0),
        (x, bottom + arm_half_thickness, (rear + front) / 2.0),
        part="arm",
    )
    post_bottom = p["seat_height"] - OVERLAP
    post_top = bottom + arm_half_thickness
    post = box(
        (arm_half_width, (post_top - post_bottom) / 2.0, arm_half_width),
        (x, (post_top + post_bottom) / 2.0, front + arm_half_width),
        part="arm",
    )
    return [arm, post, arm.mirrored(0), post.mirrored(0)]
