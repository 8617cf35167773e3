"""Procedural displays, in the raw frame of :mod:`shapes.furniture_parts` (metres, floor ``y = 0``,
+Y up).

A display is a thin panel (the bezel) with a screen standing slightly proud of its -Z face and a
smaller back housing behind it, on one of three stands: a neck on a flat rectangular or round base
(the panel may be tilted backwards), two feet with uprights near the panel's sides, or a low wide
slab into which the panel's lower edge is sunk. The screen faces -Z; every stand part is behind it
or below it.
"""

from __future__ import annotations

import math

import numpy as np

from shapes.furniture_parts import OVERLAP, SYM_NONE, choice, uniform
from shapes.primitives import Primitive, axis_rotation, box, cylinder

_SCREEN_PROUD = 0.002
_POST_HALF_DEPTH = 0.008


def sample(rng: np.random.Generator) -> dict:
    """Draw the parameters of one display (lengths in metres, angles in degrees)."""
    p = {
        "panel_width": uniform(rng, 0.35, 1.0),
        "aspect": uniform(rng, 1.3, 2.4),
        "panel_thickness": uniform(rng, 0.008, 0.03),
        "bezel": uniform(rng, 0.004, 0.03),
        "back_depth": uniform(rng, 0.02, 0.08),
        "back_fraction": uniform(rng, 0.5, 0.85),
        "stand": choice(rng, ("neck", "two_feet", "slab")),
    }
    if p["stand"] == "neck":
        p["neck_width"] = uniform(rng, 0.03, 0.1)
        p["neck_depth"] = uniform(rng, 0.5, 0.9) * p["back_depth"]
        p["base_shape"] = choice(rng, ("rectangular", "round"))
        p["base_width"] = uniform(rng, 0.18, 0.45)
        p["base_depth"] = uniform(rng, 0.12, 0.25)
        p["base_thickness"] = uniform(rng, 0.008, 0.025)
        p["lift"] = uniform(rng, 0.04, 0.15)
        p["tilt_deg"] = uniform(rng, 0.0, 12.0)
    elif p["stand"] == "two_feet":
        p["foot_spread"] = uniform(rng, 0.55, 0.85)
        p["foot_length"] = uniform(rng, 0.12, 0.3)
        p["foot_thickness"] = uniform(rng, 0.01, 0.025)
        p["post_width"] = uniform(rng, 0.02, 0.05)
        p["lift"] = uniform(rng, 0.02, 0.08)
    else:
        p["slab_width"] = uniform(rng, 0.5, 1.05) * p["panel_width"]
        p["slab_depth"] = uniform(rng, 0.12, 0.3)
        p["slab_height"] = uniform(rng, 0.02, 0.08)
    return p


def symmetry(p: dict) -> str:
    """A display has a screen at the front and a housing at the back: no turn about +Y maps it onto
    itself."""
    return SYM_NONE


def build(p: dict) -> list[Primitive]:
    """The display's parts in the raw frame."""
    stand, panel_frame = {"neck": _neck, "two_feet": _two_feet, "slab": _slab}[p["stand"]](p)
    rotation, origin = panel_frame
    return [part.transformed(rotation, origin) for part in _panel(p)] + stand


def _panel_height(p: dict) -> float:
    """The panel's height (along Y in its frame), from its width and aspect ratio."""
    return p["panel_width"] / p["aspect"]


def _back_centre_z(p: dict) -> float:
    """z of the back housing's centre in the panel's frame."""
    return (p["panel_thickness"] + p["back_depth"] - OVERLAP) / 2.0


def _panel(p: dict) -> list[Primitive]:
    """Bezel panel, screen and back housing in the panel's frame (centred, screen towards -Z)."""
    half_w, half_h, half_t = (
        p["panel_width"] / 2.0,
        _panel_height(p) / 2.0,
        p["panel_thickness"] / 2.0,
    )
    bezel = box((half_w, half_h, half_t), part="panel")
    screen = box(
        (half_w - p["bezel"], half_h - p["bezel"], _SCREEN_PROUD),
        (0.0, 0.0, -half_t),
        part="screen",
    )
    fraction = p["back_fraction"]
    back = box(
        (fraction * half_w, fraction * half_h, (p["back_depth"] + OVERLAP) / 2.0),
        (0.0, 0.0, _back_centre_z(p)),
        part="back",
    )
    return [bezel, screen, back]


def _neck(p: dict) -> tuple[list[Primitive], tuple[np.ndarray, np.ndarray]]:
    """A vertical neck from a flat base up to the back housing's centre; the panel tilts back about
    X.

    Returns the stand's parts and the panel frame's (3, 3) rotation and (3,) origin.
    """
    thickness = p["base_thickness"]
    rotation = axis_rotation((1.0, 0.0, 0.0), math.radians(p["tilt_deg"]))
    origin = np.array([0.0, thickness + p["lift"] + _panel_height(p) / 2.0, 0.0])
    attach = origin + rotation @ (0.0, 0.0, _back_centre_z(p))
    base_centre = (0.0, thickness / 2.0, attach[2] - 0.2 * p["base_depth"])
    if p["base_shape"] == "round":
        base = cylinder(p["base_width"] / 2.0, thickness / 2.0, base_centre, part="base")
    else:
        base = box(
            (p["base_width"] / 2.0, thickness / 2.0, p["base_depth"] / 2.0),
            base_centre,
            part="base",
        )
    bottom = thickness / 2.0
    neck = box(
        (p["neck_width"] / 2.0, (attach[1] - bottom) / 2.0, p["neck_depth"] / 2.0),
        (0.0, (attach[1] + bottom) / 2.0, attach[2]),
        part="neck",
    )
    return [base, neck], (rotation, origin)


def _two_feet(p: dict) -> tuple[list[Primitive], tuple[np.ndarray, np.ndarray]]:
    """Two feet along Z near the panel's sides, with uprights rising behind the panel into its lower
    third.

    Returns the stand's parts and the panel frame's (3, 3) rotation and (3,) origin.
    """
    height, thickness = _panel_height(p), p["foot_thickness"]
    origin = np.array([0.0, thickness + p["lift"] + height / 2.0, 0.0])
    x = p["foot_spread"] * (p["panel_width"] / 2.0 - p["post_width"])
    post_z = p["panel_thickness"] / 2.0 + _POST_HALF_DEPTH - OVERLAP
    foot = box(
        (p["post_width"] / 2.0, thickness / 2.0, p["foot_length"] / 2.0),
        (x, thickness / 2.0, post_z),
        part="foot",
    )
    bottom, top = thickness / 2.0, origin[1] - height / 6.0
    post = box(
        (p["post_width"] / 2.0, (top - bottom) / 2.0, _POST_HALF_DEPTH),
        (x, (top + bottom) / 2.0, post_z),
        part="post",
    )
    return [foot, post, foot.mirrored(0), post.mirrored(0)], (np.eye(3), origin)


def _slab(p: dict) -> tuple[list[Primitive], tuple[np.ndarray, np.ndarray]]:
    """A low slab under the panel, into which the panel's lower edge sinks (not as deep as the
    bezel).

    Returns the stand's parts and the panel frame's (3, 3) rotation and (3,) origin.
    """
    height = p["slab_height"]
    slab = box(
        (p["slab_width"] / 2.0, height / 2.0, p["slab_depth"] / 2.0),
        (0.0, height / 2.0, 0.0),
        part="base",
    )
    origin = np.array([0.0, height - 0.5 * p["bezel"] + _panel_height(p) / 2.0, 0.0])
    return [slab], (np.eye(3), origin)
