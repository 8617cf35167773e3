"""Procedural tables, in the raw frame of :mod:`shapes.furniture_parts` (metres, floor ``y = 0``, +Y
up).

A table is a top (a rectangular box with ``width > depth``, a square box, or a round disc) on one of
three bases: four corner legs (straight or splayed, with an optional apron under the top), a central
pedestal (a column on a disc or on a four-armed cross), or a trestle (two end supports on feet
joined by a stretcher along X). Every base is built from exact rotated or mirrored copies, so each
table is invariant under the turns about +Y that :func:`symmetry` reports.
"""

from __future__ import annotations

import math

import numpy as np

from shapes.furniture_parts import (
    LEG_PROFILES,
    OVERLAP,
    SYM_ROTATE_UP_2,
    SYM_ROTATE_UP_4,
    SYM_ROTATE_UP_INF,
    choice,
    corner_legs,
    rotated_copies,
    star_base,
    uniform,
)
from shapes.primitives import Primitive, box, cylinder

_CROSS_HALF_WIDTH = 0.03
_CROSS_HALF_HEIGHT = 0.02
_CROSS_FOOT_RADIUS = 0.03


def sample(rng: np.random.Generator) -> dict:
    """Draw the parameters of one table (lengths in metres, angles in degrees)."""
    p = {"top": choice(rng, ("rectangular", "square", "round"))}
    if p["top"] == "rectangular":
        p["width"] = uniform(rng, 0.9, 2.0)
        p["depth"] = p["width"] * uniform(rng, 0.45, 0.8)
    elif p["top"] == "square":
        p["width"] = p["depth"] = uniform(rng, 0.6, 1.2)
    else:
        p["radius"] = uniform(rng, 0.3, 0.7)
    p["height"] = uniform(rng, 0.4, 0.95)
    p["top_thickness"] = uniform(rng, 0.025, 0.06)
    p["base"] = choice(rng, ("four_legs", "pedestal", "trestle"))
    half_min = float(_top_half_extents(p).min())
    if p["base"] == "four_legs":
        p["legs"] = choice(rng, ("straight", "splayed"))
        p["leg_profile"] = choice(rng, LEG_PROFILES)
        p["leg_thickness"] = uniform(rng, 0.018, 0.045)
        p["leg_inset"] = uniform(rng, 0.0, 0.1) * half_min
        if p["legs"] == "splayed":
            p["leg_splay_deg"] = uniform(rng, 2.0, 7.0)
        p["apron"] = choice(rng, ("none", "apron"))
        if p["apron"] == "apron":
            p["apron_height"] = uniform(rng, 0.05, 0.12)
    elif p["base"] == "pedestal":
        p["column_radius"] = uniform(rng, 0.04, 0.1)
        p["pedestal_base"] = choice(rng, ("disc", "cross"))
        p["base_radius"] = uniform(rng, 0.45, 0.8) * half_min
        if p["pedestal_base"] == "disc":
            p["base_thickness"] = uniform(rng, 0.02, 0.05)
        else:
            p["base_lift"] = uniform(rng, 0.01, 0.03)
    else:
        p["support_thickness"] = uniform(rng, 0.02, 0.045)
        p["support_width"] = uniform(rng, 0.1, 0.3)
        p["support_position"] = uniform(rng, 0.5, 0.8)
        p["foot_length"] = uniform(rng, 0.6, 0.9)
        p["foot_height"] = uniform(rng, 0.03, 0.07)
        p["stretcher_level"] = uniform(rng, 0.0, 0.6)
    return p


def symmetry(p: dict) -> str:
    """The Scan2CAD label of the table's rotational symmetry about +Y.

    A rectangular top, or a trestle, allows only the half turn; a square top on four legs or a
    pedestal, and a round top on four legs or a cross, allow the quarter turn; a round top on a
    pedestal and disc allows every turn.
    """
    if p["top"] == "rectangular" or p["base"] == "trestle":
        return SYM_ROTATE_UP_2
    if p["top"] == "round" and p["base"] == "pedestal" and p["pedestal_base"] == "disc":
        return SYM_ROTATE_UP_INF
    return SYM_ROTATE_UP_4


def build(p: dict) -> list[Primitive]:
    """The table's parts in the raw frame."""
    half_top = p["top_thickness"] / 2.0
    centre = (0.0, p["height"] - half_top, 0.0)
    if p["top"] == "round":
        top = cylinder(p["radius"], half_top, centre, part="top")
    else:
        top = box((p["width"] / 2.0, half_top, p["depth"] / 2.0), centre, part="top")
    base = {"four_legs": _four_legs, "pedestal": _pedestal, "trestle": _trestle}[p["base"]](p)
    return [top, *base]


def _top_half_extents(p: dict) -> np.ndarray:
    """(2,) half extents along X and Z of the top's footprint (of a square inscribed in a round
    top)."""
    if p["top"] == "round":
        return np.full(2, p["radius"] / math.sqrt(2.0))
    return np.array([p["width"], p["depth"]]) / 2.0


def _top_mid_y(p: dict) -> float:
    """Height of the top's middle plane, where the supports end."""
    return p["height"] - p["top_thickness"] / 2.0


def _four_legs(p: dict) -> list[Primitive]:
    """Four corner legs under the top's corners (the inscribed square's for a round top), with an
    apron."""
    half_x, half_z = _top_half_extents(p) - p["leg_inset"] - p["leg_thickness"]
    legs = corner_legs(
        p["leg_profile"],
        half_x,
        half_z,
        _top_mid_y(p),
        p["leg_thickness"],
        math.radians(p.get("leg_splay_deg", 0.0)),
    )
    if p["apron"] == "none":
        return legs
    # Boards joining the legs' upper ends just under the top, in the legs' planes.
    half_height, half_thickness = p["apron_height"] / 2.0, p["leg_thickness"] / 2.0
    y = p["height"] - p["top_thickness"] - half_height + OVERLAP
    front = box((half_x, half_height, half_thickness), (0.0, y, -half_z), part="apron")
    if half_x == half_z:
        return legs + rotated_copies([front], 4)
    side = box((half_thickness, half_height, half_z), (half_x, y, 0.0), part="apron")
    return legs + rotated_copies([front, side], 2)


def _pedestal(p: dict) -> list[Primitive]:
    """A central column on a disc or on a cross with four arms along +-X and +-Z."""
    if p["pedestal_base"] == "disc":
        half = p["base_thickness"] / 2.0
        base = [cylinder(p["base_radius"], half, (0.0, half, 0.0), part="base")]
        bottom = half
    else:
        base = star_base(
            4,
            p["base_radius"],
            _CROSS_HALF_WIDTH,
            _CROSS_HALF_HEIGHT,
            p["base_lift"],
            _CROSS_FOOT_RADIUS,
        )
        bottom = p["base_lift"]
    top = _top_mid_y(p)
    column = cylinder(
        p["column_radius"], (top - bottom) / 2.0, (0.0, (top + bottom) / 2.0, 0.0), part="column"
    )
    return [*base, column]


def _trestle(p: dict) -> list[Primitive]:
    """Two upright boards on feet along Z at ``x = +-support_position * half width``, joined along
    X."""
    half_x, half_z = _top_half_extents(p)
    x = p["support_position"] * half_x
    foot_half = (p["foot_height"] / 2.0, p["foot_length"] * half_z)
    foot = box(
        (2.0 * p["support_thickness"], foot_half[0], foot_half[1]),
        (x, foot_half[0], 0.0),
        part="foot",
    )
    bottom, top = foot_half[0], _top_mid_y(p)
    support = box(
        (p["support_thickness"], (top - bottom) / 2.0, min(p["support_width"] / 2.0, foot_half[1])),
        (x, (top + bottom) / 2.0, 0.0),
        part="support",
    )
    # A beam of section 4t x 2t (height x depth), at stretcher_level between the feet and the top.
    beam = p["support_thickness"]
    low, high = p["foot_height"] + 2.0 * beam, p["height"] - p["top_thickness"] - 2.0 * beam
    stretcher = box(
        (x, 2.0 * beam, beam),
        (0.0, low + p["stretcher_level"] * (high - low), 0.0),
        part="stretcher",
    )
    return [*rotated_copies([foot, support], 2), stretcher]
