"""Initial estimates: supplement B.4's for the synthetic trajectories and the supplement's for real
scans.

Synthetic (:func:`initial_estimate`): translation = the true one + U[−noise, noise] per axis (0.3),
scale U[low, high] per axis ([0.7, 1.3]), a rotation drawn by one of :data:`INIT_ROTATIONS` and the
mean training latent. Frames: world = the trajectory's first camera. The paper's "a random
orientation" has two readings: ``haar`` (uniform on SO(3), mean error ≈ 126°) and ``axis_angle``
with 90° (the truth turned about a random axis by U[0°, 90°]: what the authors' public code draws,
mean error 45°); ``yaw`` is the upright start of the paper's real-data experiments
(docs/paper_map.md).

Real data (:func:`observed_initial_estimate`, "Details of Experiments with Real Data"): "We
initialized the translation with the median of the 3D point clouds constructed from the ones inside
the instance mask of the first frame depth image. The rotation is initialized with a random
direction perpendicular to the floor. The scale is set so that the diagonal of the object bounding
box is 1 m for the Chair and Display categories, and 2 m for the Cabinet and Table categories. The
initial shape is the mean of the latent codes of all the DeepDDF training samples in the category."
Read here as: the per-axis median of the first frame's masked points (:func:`masked_points_median`);
the object's +Y (up) along the floor normal and a uniformly random yaw about it; the isotropic scale
that gives the unit-diagonal canonical box the category's diagonal
(:data:`INITIAL_DIAGONAL_METRES`); the mean latent. Frames: world = whatever ``cam_to_world`` maps
into (the scan's coordinates, or the first camera), metres.
"""

from __future__ import annotations

import math

import torch

from geometry.cameras import depth_to_points
from geometry.rotations import (
    random_rotations,
    random_rotations_about_gravity,
    random_rotations_within,
    spread_rotations,
    spread_yaws,
    two_axis_to_matrix,
)
from geometry.transforms import transform_points
from networks.estimate import Estimate

INITIAL_DIAGONAL_METRES = {"chair": 1.0, "display": 1.0, "cabinet": 2.0, "table": 2.0}
"""The initial bounding-box diagonal per category on real data, metres (the canonical box has
diagonal 1)."""

INIT_ROTATIONS = ("haar", "axis_angle", "yaw")
"""How :func:`initial_estimate` draws the initial rotation ``R₀`` from the true ``R``: ``haar``
uniform on SO(3) (independent of ``R``); ``axis_angle`` ``A·R`` with ``A`` a turn about a uniformly
random axis by an angle uniform in [0, max] (max 0: the truth itself); ``yaw`` ``R·R_y(θ)``, θ
uniform in [0, 2π): upright (the object's +Y, up, kept) with a random yaw about it."""


def sample_seed(seed: int, instance: int, trajectory: int) -> int:
    """The generator seed of one trajectory's fixed initial estimate (validation, test, predict): a
    function of ``(seed, instance, trajectory)`` only, so it does not depend on batching or on the
    process."""
    return hash((seed, instance, trajectory)) % (2**63)


def initial_estimate(
    translation: torch.Tensor,
    mean_latent: torch.Tensor,
    translation_noise: float = 0.3,
    scale_range: tuple[float, float] = (0.7, 1.3),
    seeds: list[int] | None = None,
    *,
    rotation: torch.Tensor | None = None,
    rotation_mode: str = "haar",
    rotation_max_deg: float = 90.0,
    starts: int = 1,
) -> Estimate:
    """The initial estimates of B trajectories, ``starts`` (H) per trajectory.

    Each trajectory's generator draws its translation noise, then its scale, then its rotation, so
    the translations and scales do not depend on ``rotation_mode`` (a basin of convergence compares
    starts that differ in the rotation only), and ``haar`` draws what it drew before the other modes
    existed.

    With H > 1 starts (multi-start, :mod:`estimation.multi_start`) a trajectory's H estimates share
    its translation and scale and cover the rotations: ``haar`` turns the even spread
    :func:`~geometry.rotations.spread_rotations` (H) by the trajectory's Haar draw ``G`` (``G·Qᵢ``:
    each start is Haar-uniform, together they cover SO(3)); ``yaw`` turns H evenly spaced yaws by
    the trajectory's draw; ``axis_angle`` draws H independent turns. H = 1 draws what a single start
    draws.

    Args:
        translation: (B, 3) true translations (world frame). mean_latent: (Z,) the initial shape.
        translation_noise: half-width of the uniform per-axis translation noise. scale_range:
            ``(low, high)`` of the uniform per-axis scale.
        seeds: B generator seeds (:func:`sample_seed`) for fixed estimates, or None to draw from
            torch's global generator (training).
        rotation: (B, 3, 3) true rotations ``R_world_obj``; needed by every mode but ``haar``.
        rotation_mode: one of :data:`INIT_ROTATIONS`. rotation_max_deg: ``axis_angle``'s largest
            turn, degrees in [0, 180]. starts: H, the initial estimates per trajectory.

    Returns:
        An :class:`Estimate` of B·H rows on ``translation``'s device and dtype, trajectory-major
        (row b·H + h is start h of trajectory b); ``z`` is ``mean_latent`` expanded to (B·H, Z).

    Raises:
        ValueError: for an unknown ``rotation_mode``, a ``rotation_max_deg`` outside [0, 180], a
            missing or misshapen ``rotation``, a seed count other than B, or ``starts`` below 1.
    """
    size = len(translation)
    if starts < 1:
        raise ValueError(f"starts must be at least 1, got {starts}")
    if seeds is not None and len(seeds) != size:
        raise ValueError(f"seeds: need one per trajectory ({size}), got {len(seeds)}")
    check_rotation_mode(rotation_mode, rotation_max_deg)
    if rotation_mode != "haar" and (rotation is None or rotation.shape != (size, 3, 3)):
        raise ValueError(
            f"rotation_mode {rotation_mode!r} turns the true rotation: pass rotation as ({size}, "
            f"3, 3), got {None if rotation is None else tuple(rotation.shape)}"
        )
    low, high = scale_range
    noise, scale, turns = [], [], []
    for i in range(size):
        generator = None if seeds is None else torch.Generator().manual_seed(seeds[i])
        noise.append((torch.rand(3, generator=generator) * 2 - 1) * translation_noise)
        scale.append(torch.rand(3, generator=generator) * (high - low) + low)
        turns.append(_draw_turns(rotation_mode, rotation_max_deg, starts, generator))
    device, dtype = translation.device, translation.dtype
    turns = torch.cat(turns).to(device, dtype)  # (B·H, 3, 3)
    truth = (
        None if rotation is None else rotation.to(device, dtype).repeat_interleave(starts, dim=0)
    )
    if rotation_mode == "haar":
        start = turns
    elif rotation_mode == "axis_angle":
        start = turns @ truth
    else:
        start = truth @ turns
    position = (translation + torch.stack(noise).to(device, dtype)).repeat_interleave(starts, dim=0)
    return Estimate.from_pose(
        start,
        torch.stack(scale).to(device, dtype).repeat_interleave(starts, dim=0),
        position,
        mean_latent.expand(size * starts, -1),
    )


def check_rotation_mode(rotation_mode: str, rotation_max_deg: float) -> None:
    """Refuse a ``rotation_mode`` not in :data:`INIT_ROTATIONS` or a ``rotation_max_deg`` outside
    [0, 180]."""
    if rotation_mode not in INIT_ROTATIONS:
        raise ValueError(f"init_rotation must be one of {INIT_ROTATIONS}, got {rotation_mode!r}")
    if not 0.0 <= rotation_max_deg <= 180.0:
        raise ValueError(
            f"init_rotation_max_deg must lie in [0, 180] degrees, got {rotation_max_deg}"
        )


def _draw_turns(
    rotation_mode: str, rotation_max_deg: float, starts: int, generator: torch.Generator | None
) -> torch.Tensor:
    """(H, 3, 3) one trajectory's draws: the rotations themselves (``haar``) or the turns applied to
    the truth."""
    if rotation_mode == "axis_angle":
        return random_rotations_within(starts, math.radians(rotation_max_deg), generator=generator)
    if rotation_mode == "haar":
        offset = random_rotations(1, generator=generator)
        return offset if starts == 1 else offset @ spread_rotations(starts)
    offset = random_rotations_about_gravity(1, generator=generator)
    return offset if starts == 1 else offset @ spread_yaws(starts)


def masked_points_median(
    depth: torch.Tensor, mask: torch.Tensor, intrinsics: torch.Tensor, cam_to_world: torch.Tensor
) -> torch.Tensor:
    """Per-axis median of the world-frame points of each image's masked pixels with a depth
    measurement.

    For an even number of points the median is the lower of the two middle values
    (``torch.median``), not their mean.

    Args:
        depth: (B, H, W) z-depth, 0 = no measurement. mask: (B, H, W) bool, the object's pixels.
        intrinsics: (B, 3, 3) ``K``. cam_to_world: (B, 4, 4) ``T_world_cam`` (OpenCV axes).

    Returns:
        (B, 3) world-frame medians, in ``depth``'s dtype.

    Raises:
        ValueError: for shapes that disagree, a non-bool mask, or a sample with no masked pixel of
            depth > 0 (naming the sample).
    """
    if depth.ndim != 3 or mask.shape != depth.shape:
        raise ValueError(
            f"depth must be (B, H, W) and mask the same shape, got {tuple(depth.shape)} and "
            f"{tuple(mask.shape)}"
        )
    if mask.dtype != torch.bool:
        raise ValueError(f"mask must be bool, got {mask.dtype}")
    size = len(depth)
    if intrinsics.shape != (size, 3, 3) or cam_to_world.shape != (size, 4, 4):
        raise ValueError(
            f"intrinsics must be ({size}, 3, 3) and cam_to_world ({size}, 4, 4), got "
            f"{tuple(intrinsics.shape)} and {tuple(cam_to_world.shape)}"
        )
    camera_points = depth_to_points(depth, intrinsics.to(depth.dtype)).flatten(1, 2)  # (B, H·W, 3)
    points = transform_points(cam_to_world.to(depth.dtype), camera_points)
    valid = (mask & (depth > 0)).flatten(1)
    medians = []
    for b in range(size):
        if not valid[b].any():
            raise ValueError(
                f"mask: sample {b} holds no valid depth (no masked pixel with depth > 0)"
            )
        medians.append(points[b][valid[b]].median(dim=0).values)
    return torch.stack(medians)


def observed_initial_estimate(
    depth: torch.Tensor,
    mask: torch.Tensor,
    intrinsics: torch.Tensor,
    cam_to_world: torch.Tensor,
    up: torch.Tensor,
    diagonal: torch.Tensor,
    mean_latent: torch.Tensor,
    seeds: list[int] | None = None,
    starts: int = 1,
) -> Estimate:
    """The real-data initial estimates of B objects from their first frames, ``starts`` (H) per
    object.

    Args:
        depth, mask, intrinsics, cam_to_world: each object's first frame, as
            :func:`masked_points_median`.
        up: (B, 3) the floor normal (pointing up) in the world frame; normalised here.
        diagonal: (B,) the initial bounding-box diagonal, metres (:data:`INITIAL_DIAGONAL_METRES`).
        mean_latent: (Z,) the initial shape, the mean of the category's DeepDDF training latents.
        seeds: B generator seeds for reproducible yaws, or None to draw from torch's global
            generator.
        starts: H; with H > 1 an object's starts are H yaws evenly spaced from its drawn one
            (multi-start).

    Returns:
        An :class:`Estimate` of B·H rows (object-major) in the world frame, in ``depth``'s device
        and dtype: ``p`` the masked points' median, ``R`` with ``R[:, 1]`` = ``up`` and a yaw about
        it uniform in [0, 2π), ``s = diagonal · (1, 1, 1)`` (the canonical box has a unit diagonal),
        ``z`` = ``mean_latent`` expanded.

    Raises:
        ValueError: for a zero-length or non-finite ``up``, a non-positive or non-finite
            ``diagonal``, shapes that disagree, a seed count other than B, or a sample without valid
            masked depth.
    """
    size = len(depth)
    if up.shape != (size, 3) or diagonal.shape != (size,):
        raise ValueError(
            f"up must be ({size}, 3) and diagonal ({size},), got {tuple(up.shape)} and "
            f"{tuple(diagonal.shape)}"
        )
    if not torch.isfinite(up).all() or (torch.linalg.vector_norm(up, dim=-1) < 1e-6).any():
        raise ValueError("up must be finite and non-zero")
    if not (torch.isfinite(diagonal).all() and (diagonal > 0).all()):
        raise ValueError("diagonal must be positive and finite")
    if seeds is not None and len(seeds) != size:
        raise ValueError(f"seeds: need one per object ({size}), got {len(seeds)}")
    if starts < 1:
        raise ValueError(f"starts must be at least 1, got {starts}")
    translation = masked_points_median(depth, mask, intrinsics, cam_to_world)
    device, dtype = depth.device, depth.dtype
    yaws = []
    for i in range(size):
        generator = None if seeds is None else torch.Generator().manual_seed(seeds[i])
        yaw = random_rotations_about_gravity(1, generator, torch.float64)
        yaws.append(yaw if starts == 1 else yaw @ spread_yaws(starts, torch.float64))
    # a zero red axis makes two_axis_to_matrix pick a fixed one perpendicular to up (its documented
    # fallback)
    upright = two_axis_to_matrix(up.double(), torch.zeros_like(up, dtype=torch.float64))
    rotation = (upright.repeat_interleave(starts, dim=0) @ torch.cat(yaws)).to(device, dtype)
    scale = diagonal.to(device, dtype).repeat_interleave(starts)[:, None].repeat(1, 3)
    return Estimate.from_pose(
        rotation,
        scale,
        translation.repeat_interleave(starts, dim=0),
        mean_latent.to(device, dtype).expand(size * starts, -1),
    )
