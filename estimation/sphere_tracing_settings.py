"""Settings and result of the DIST-style sphere tracer
(:func:`estimation.sphere_tracing.trace_depth`).

The defaults are DIST's published renderer settings (Liu et al., CVPR 2020) where DIST has one.
Every length is in canonical object-frame units, where objects have a unit bounding-box diagonal and
lie within radius 0.5 of the origin; DIST's DeepSDF shapes fill the unit sphere, twice as large, and
its convergence threshold is kept as a number, so relative to the object it is twice as loose here.
docs/sphere_tracing.md explains each acceleration and gives measured costs.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

NORMAL_METHODS = ("autograd", "central", "none")


@dataclass(frozen=True)
class TracingSettings:
    """How rays are marched. One ray per pixel centre (DIST's sampling parameter K = 1, as in the
    paper's Table 2); nothing here changes that.

    Attributes:
        max_steps: marching steps per ray and resolution level (50, DIST's ``march_step``) when
            ``level_steps`` is None. A ray that has not converged after them is background.
        level_steps: the marching steps of each level, coarsest first, one per entry of ``levels``,
            or None (None). None traces every level to convergence (up to ``max_steps``) and starts
            the next level's rays where the coarse level's unbounding spheres prove it safe
            (``levels``, below): the exact setting. A tuple is DIST's schedule
            (:data:`DIST_LEVEL_STEPS`, its 50 steps in all split 3/3/44): a coarse level marches
            only its few steps, and a ray of the next level starts where its coarse pixel's ray
            stopped (nearest coarse pixel, no margin; at least its own sphere entry). A surface that
            the coarse ray stepped past (thin parts, silhouettes) is then lost, which DIST accepts
            for the saved evaluations: docs/sphere_tracing.md measures both against a converged
                reference.
        omega: over-relaxation ω of enhanced sphere tracing (1.5, DIST's ``ray_marching_ratio``): a
            ray steps ``ω·d``; where the unbounding spheres of two consecutive points do not overlap
            (``|d_new| + |d_old| < ω·|d_old|``) a surface may lie in the gap, so the ray goes back
            to ``t_old + d_old`` and continues with ω = 1. ``1`` is plain sphere tracing. Must lie
            in [1, 2).
        threshold: a ray has converged where ``|sdf| < threshold`` (5e-5, DIST's value; here it is 1
            % of a pixel's footprint at distance 1 in a 256² image with a 60° field of view, 4.5e-3,
            and far below what a learned SDF resolves).
        levels: coarse-to-fine pixel strides, coarsest first, ending with 1, each a multiple of the
            next ((4, 2, 1), DIST's ``scale_list``; ``(1,)`` traces the full image only). With
            ``level_steps`` None, every level is traced to convergence; its unbounding spheres,
            narrowed by the lateral gap to the next level's rays (``start_margin``), cover each of
            its rays up to a distance without a break (to just before the surface for a hit, often
            to the sphere exit for a miss); a ray of the next level starts at the smallest such
            distance in its coarse pixel's 3 × 3 neighbourhood, or at its own sphere entry if that
            is farther, and one that would start beyond its sphere exit is background without an SDF
            evaluation. (A ray that an inexact SDF lets start inside the object steps back to its
            surface on the negative values, as every ray that finds itself inside does.)
        start_margin: the lateral gap between the rays of consecutive levels, in footprints of the
            coarser level's pixels, ``start_margin · stride / min(fx, fy)`` times the distance (×
            the condition number of ``cam_to_obj``'s linear part) (1.0). A finer ray lies at most
            ``(1 − 1/ratio)/√2`` coarse footprints from its coarse pixel's ray (0.35 for the stride
            ratio 2), so 1.0 leaves a factor of ~3. Not in DIST, which marches its coarse levels 3
            steps each and lets the finer rays continue from there (``level_steps``, which does not
            use the margin).
        prune: evaluate only the rays still marching at each step (True). False evaluates, at every
            step, every ray the level marches (the finished ones again at their last point) until
            all have finished: the cost without pruning.
        grad_steps: steps recomputed with autograd after the march (3). The march runs without
            gradient; then ``grad_steps`` plain (ω = 1) steps ``t ← t + sdf(o + t·d)`` from the
            converged distance make the depth differentiable w.r.t. the SDF's parameters (and the
            camera). Their derivative is the exact implicit one times ``1 − (1 − cos
            α)^grad_steps``, α the angle between the ray and the surface normal: 2.5 % short at 45°,
            12.5 % at 60°, exact head-on. A render that needs no gradient (timing, display) sets 0,
            as DIST does outside its optimisation.
        max_step: the largest step, or None (None). DIST clamps every step to DeepSDF's training
            clamp (0.1 in its unit-sphere units): a learned SDF's values beyond its clamp are
            extrapolation. Give a learned SDF its training clamp δ here; leave None for exact SDFs.
        radius: the bounding sphere where rays start and leave (0.5: the canonical frame's objects
            fit in it).
        normals: ``"autograd"`` (default: the SDF's exact gradient by one backward pass; needs an
            SDF that autograd can differentiate, and no ``torch.inference_mode``) or ``"central"``
            (central differences, 6 extra evaluations per hit, for SDFs without autograd such as
            numpy ones) or ``"none"`` (depth only: :attr:`TracedDepth.normals` is None; what a
            depth-only renderer such as DeepDDF is timed against, and what a depth objective needs).
        normal_step: the central differences' half step (1e-4).
        chunk_points: the most points per call of the SDF, or None (None: all of a marching step's
            points in one call). A network SDF's memory grows with the points per call, so a bound
            makes its peak memory comparable with a renderer that works in chunks of as many
            evaluations (DeepDDF's ``chunk_rays``).
    """

    max_steps: int = 50
    level_steps: tuple[int, ...] | None = None
    omega: float = 1.5
    threshold: float = 5e-5
    levels: tuple[int, ...] = (4, 2, 1)
    start_margin: float = 1.0
    prune: bool = True
    grad_steps: int = 3
    max_step: float | None = None
    radius: float = 0.5
    normals: str = "autograd"
    normal_step: float = 1e-4
    chunk_points: int | None = None

    def __post_init__(self):
        object.__setattr__(self, "levels", tuple(int(level) for level in self.levels))
        if self.level_steps is not None:
            object.__setattr__(self, "level_steps", tuple(int(steps) for steps in self.level_steps))
            if len(self.level_steps) != len(self.levels) or min(self.level_steps) < 1:
                raise ValueError(
                    "TracingSettings.level_steps must give a positive step count for each of the "
                    f"{len(self.levels)} levels {self.levels}, got {self.level_steps}"
                )
        if self.max_steps < 1:
            raise ValueError(f"TracingSettings.max_steps must be at least 1, got {self.max_steps}")
        if not 1.0 <= self.omega < 2.0:
            raise ValueError(f"TracingSettings.omega must lie in [1, 2), got {self.omega}")
        for name in ("threshold", "radius", "normal_step"):
            if not getattr(self, name) > 0.0:
                raise ValueError(
                    f"TracingSettings.{name} must be positive, got {getattr(self, name)}"
                )
        if not self.start_margin >= 0.0:
            raise ValueError(
                f"TracingSettings.start_margin must be non-negative, got {self.start_margin}"
            )
        if self.max_step is not None and not self.max_step > 0.0:
            raise ValueError(
                f"TracingSettings.max_step must be positive or None, got {self.max_step}"
            )
        if self.chunk_points is not None and self.chunk_points < 1:
            raise ValueError(
                f"TracingSettings.chunk_points must be positive or None, got {self.chunk_points}"
            )
        if self.grad_steps < 0:
            raise ValueError(
                f"TracingSettings.grad_steps must be non-negative, got {self.grad_steps}"
            )
        if self.normals not in NORMAL_METHODS:
            raise ValueError(
                f"TracingSettings.normals must be one of {NORMAL_METHODS}, got {self.normals!r}"
            )
        levels = self.levels
        if (
            not levels
            or levels[-1] != 1
            or min(levels) < 1
            or any(
                coarse <= fine or coarse % fine
                for coarse, fine in zip(levels, levels[1:], strict=False)
            )
        ):
            raise ValueError(
                "TracingSettings.levels must be decreasing strides ending with 1, each a multiple "
                f"of the next, e.g. (4, 2, 1); got {levels}"
            )

    def steps_of_level(self, level: int) -> int:
        """The marching steps of level ``level`` (0 = the coarsest)."""
        return self.max_steps if self.level_steps is None else self.level_steps[level]


DIST_LEVEL_STEPS = (3, 3, 44)
"""DIST's step schedule over its levels (4, 2, 1): ``march_step_list`` [3, 3, -1] of its 50
``march_step``."""


@dataclass
class TracedDepth:
    """One sphere-traced view.

    Attributes:
        depth: (H, W) z-depth in the camera frame, 0 where no surface was hit; differentiable w.r.t.
            the SDF's parameters (and the camera) through :attr:`TracingSettings.grad_steps`.
        mask: (H, W) bool, the rays that converged on a surface inside the bounding sphere.
        normals: (H, W, 3) unit outward surface normals (the normalised SDF gradient) in the OpenCV
            camera frame, 0 off the mask; None with ``TracingSettings(normals="none")``.
        sdf_points: how many points the SDF was evaluated at in total (all levels, the gradient
            steps and the normals).
        steps: marching iterations (batched SDF calls while marching), summed over the levels.
    """

    depth: torch.Tensor
    mask: torch.Tensor
    normals: torch.Tensor | None
    sdf_points: int
    steps: int
