"""Shared vocabulary of the per-category furniture generators (``shapes/furniture_*.py``).

Every generator builds its parts in a *raw frame*: metre-like units, the floor is the plane ``y =
0`` with the object standing on it (+Y up), the object is roughly centred on the Y axis and its
front faces -Z. :mod:`shapes.furniture` later maps the raw frame to the canonical one by a uniform
similarity.

This module holds the Scan2CAD symmetry labels, small typed wrappers of the random generator (so
that parameters are plain Python values), and parts that recur across categories: legs standing on
the floor, rotated and mirrored copies, and a star base.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

from shapes.primitives import BOX, CYLINDER, Primitive, axis_rotation, box, cylinder, strut

SYM_NONE = "__SYM_NONE"
SYM_ROTATE_UP_2 = "__SYM_ROTATE_UP_2"
SYM_ROTATE_UP_4 = "__SYM_ROTATE_UP_4"
SYM_ROTATE_UP_INF = "__SYM_ROTATE_UP_INF"
SYMMETRIES = (SYM_NONE, SYM_ROTATE_UP_2, SYM_ROTATE_UP_4, SYM_ROTATE_UP_INF)

OVERLAP = 0.002
"""Raw-frame depth (metres) by which attached parts are sunk into each other, so that they
overlap."""

LEG_PROFILES = ("round", "square")
_PROFILE_KINDS = {"round": CYLINDER, "square": BOX}
_UP = np.array([0.0, 1.0, 0.0])


def uniform(rng: np.random.Generator, low: float, high: float) -> float:
    """A float drawn uniformly from ``[low, high)``."""
    return float(rng.uniform(low, high))


def integer(rng: np.random.Generator, low: int, high: int) -> int:
    """An int drawn uniformly from ``low..high`` (both included)."""
    return int(rng.integers(low, high + 1))


def choice(rng: np.random.Generator, options: Sequence[str]) -> str:
    """One of the strings ``options``, drawn uniformly."""
    return options[int(rng.integers(len(options)))]


def rotate_up(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about the +Y (up) axis."""
    return axis_rotation(_UP, angle)


def rotated_copies(parts: Iterable[Primitive], count: int) -> list[Primitive]:
    """``parts`` and their images under the turns by ``2 pi k / count`` about +Y, ``k = 1 .. count -
    1``.

    The result is invariant under a turn by ``2 pi / count`` about +Y by construction.
    """
    parts = list(parts)
    return [
        part.transformed(rotate_up(2.0 * math.pi * k / count))
        for k in range(count)
        for part in parts
    ]


def floor_leg(
    profile: str, top: Sequence[float], foot: Sequence[float], thickness: float, part: str = "leg"
) -> Primitive:
    """A straight leg from the (3,) point ``top`` towards the floor point ``foot``, ending on the
    floor.

    The leg's axis runs from ``top`` towards ``foot`` (whose y is ignored) and is cut so that the
    leg's lowest point lies exactly on the floor ``y = 0``: a tilted leg's end face then dips to the
    floor at its rim instead of sinking below it.

    Args:
        profile: ``"round"`` (a cylinder of radius ``thickness``) or ``"square"`` (a box of half
            width ``thickness``).
        top: the centre of the leg's upper end face.
        foot: where the axis would meet the floor; only its x and z are used.
        thickness: radius or half width.
    """
    top = np.asarray(top, dtype=float)
    direction = np.array([foot[0], 0.0, foot[2]]) - top
    direction /= np.linalg.norm(direction)
    # With the end face centred at top + L * direction, the lowest point is at
    # top_y + L * direction_y - lateral, where the cross-section's reach `lateral` does not depend
    # on L.
    probe = strut(_PROFILE_KINDS[profile], top, top + direction, thickness, part)
    lowest = -probe.support(-_UP)
    lateral = top[1] + direction[1] - lowest
    length = (top[1] - lateral) / -direction[1]
    return strut(_PROFILE_KINDS[profile], top, top + length * direction, thickness, part)


def corner_legs(
    profile: str,
    half_x: float,
    half_z: float,
    top_y: float,
    thickness: float,
    splay: float = 0.0,
    part: str = "leg",
) -> list[Primitive]:
    """Four legs whose upper ends are at ``(+-half_x, top_y, +-half_z)``, standing on the floor ``y
    = 0``.

    Each leg leans outwards by ``splay`` radians in both the x and the z direction (0: vertical).
    The layout is invariant under a half turn about +Y, and under a quarter turn if ``half_x ==
    half_z`` (then the legs are exact quarter-turn copies of each other).
    """
    reach = top_y * math.tan(splay)
    leg = floor_leg(
        profile, (half_x, top_y, half_z), (half_x + reach, 0.0, half_z + reach), thickness, part
    )
    if half_x == half_z:
        return rotated_copies([leg], 4)
    return rotated_copies([leg, leg.mirrored(0)], 2)


def star_base(
    spokes: int,
    radius: float,
    spoke_half_width: float,
    spoke_half_height: float,
    lift: float,
    foot_radius: float,
) -> list[Primitive]:
    """A star of ``spokes`` horizontal bars (``"base"``) raised ``lift`` above the floor on
    ``"foot"`` pads.

    The bars radiate from the Y axis to ``radius``, the first along +X; their undersides are at
    ``y = lift``. Below each bar's end a vertical cylinder of ``foot_radius`` stands on the floor
    and reaches into the bar. The base is invariant under a turn by ``2 pi / spokes`` about +Y.
    """
    bar = box(
        (radius / 2.0, spoke_half_height, spoke_half_width),
        (radius / 2.0, lift + spoke_half_height, 0.0),
        part="base",
    )
    foot_height = lift + spoke_half_height
    foot = cylinder(
        foot_radius, foot_height / 2.0, (radius - foot_radius, foot_height / 2.0, 0.0), part="foot"
    )
    return rotated_copies([bar, foot], spokes)
