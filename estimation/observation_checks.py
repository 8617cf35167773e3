"""Checks of a batch's observations before the estimation loop: every problem is named with its
sample, view and field, and raised before the first iteration (not when a view becomes active, many
iterations later).

:func:`check_observations` takes the loop's :class:`~estimation.loop.Views` (B trajectories, K
views, H W pixels; docs/conventions.md: z-depth in metres with 0 = no measurement, OpenCV cameras,
``cam_to_world`` ``T_world_cam`` rigid) and returns the cleaned views with an
:class:`ObservationReport` of counts to log; :func:`check_batch` does the same on a collated batch
dict (TransPoser's trajectories or DeepDDF's single views, checked as K = 1 so that their messages
say view 0), naming samples by :func:`sample_labels`.

Policy (:class:`ObservationPolicy` holds the thresholds):

* **Padded views** (``valid`` False) are never checked, cleaned or counted; the loop never reads
  them.
* **Shapes and dtypes** — ``depth`` (B, K, H, W) floating, ``mask`` (B, K, H, W) bool,
  ``intrinsics`` (B, K, 3, 3) and ``cam_to_world`` (B, K, 4, 4) floating, ``valid`` (B, K) bool,
  ``samples`` B names: anything else is a ``ValueError`` naming the field and the expected shape.
* **Every sample needs a valid view** — else ``ValueError`` naming the sample (field ``valid``).
* **Depth inside the mask that is NaN, ±inf, 0 or negative** (no usable measurement where the mask
  says there is object) — those pixels are removed from the mask and their depth set to 0, and a
  warning counts them (the report's ``depth_nonfinite_in_mask``, ``depth_nonpositive_in_mask``,
  ``views_cleaned``). A view where they are more than ``max_invalid_depth_fraction`` (0.5) of its
  mask pixels is refused (``ValueError``: the observation is mostly missing, cleaning it would
  fabricate a silhouette).
* **Non-finite depth outside the mask** — set to 0 (= no measurement) and counted
  (``depth_nonfinite_outside_mask``): the "w/o NOCS" ablation feeds depth outside the mask to the
  network, where a NaN would surface as "observed images contain NaN". Finite depth outside the mask
  is left as it is (real sensors measure the background).
* **Empty mask of a valid view** (empty as given, or emptied by the cleaning) — ``ValueError``
  naming sample, view and field ``mask``: the loop crops every active view to its mask's box
  (:func:`geometry.crops.mask_box`). ``require_mask=False`` allows empty masks (DeepDDF's views,
  where "no object hit" is a valid target).
* **Intrinsics** — NaN/inf, or not a pinhole matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` with
  ``fx, fy > 0`` (which also makes it invertible; the zeros and the 1 within
  ``intrinsics_tolerance``): ``ValueError`` naming sample, view and field ``intrinsics``.
* **Camera poses** — NaN/inf, a last row other than ``[0, 0, 0, 1]`` (within ``pose_tolerance``), a
  rotation part that is not orthonormal (``max |RᵀR − I| > rotation_tolerance``) or is a reflection
  (``det R < 0``): ``ValueError`` naming sample, view and field ``cam_to_world``.

All problems of a batch are raised together in one ``ValueError`` (the first :data:`MAX_LISTED`,
then a count). The checks are vectorised over (B, K, H, W) and read back one small summary per call
(one device synchronisation); :func:`check_batch` builds the sample names only on the error and
warning paths. Views that need no cleaning are returned as the same tensors.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import torch

from estimation.loop import Views

logger = logging.getLogger(__name__)

MAX_LISTED = 20
"""At most this many problems are spelled out in one error or warning; the rest are counted."""


@dataclass(frozen=True)
class ObservationPolicy:
    """Thresholds of :func:`check_observations` (see the module docstring).

    Attributes:
        max_invalid_depth_fraction: a valid view whose NaN/inf/non-positive depth covers more than
            this share of its mask pixels is refused; at or below it those pixels are masked out
            (0.5).
        require_mask: valid views must keep a non-empty mask (True: TransPoser crops to the mask's
            box).
        intrinsics_tolerance: absolute tolerance on the pinhole matrix's fixed zeros and one (1e-6).
        rotation_tolerance: ``max |RᵀR − I|`` allowed for the pose's rotation part (1e-3: float32
            poses composed from several transforms are off by ~1e-6).
        pose_tolerance: absolute tolerance on the pose's last row ``[0, 0, 0, 1]`` (1e-6).
    """

    max_invalid_depth_fraction: float = 0.5
    require_mask: bool = True
    intrinsics_tolerance: float = 1e-6
    rotation_tolerance: float = 1e-3
    pose_tolerance: float = 1e-6

    def __post_init__(self):
        if not 0.0 <= self.max_invalid_depth_fraction <= 1.0:
            raise ValueError(
                "max_invalid_depth_fraction must lie in [0, 1], got "
                f"{self.max_invalid_depth_fraction}"
            )
        for name in ("intrinsics_tolerance", "rotation_tolerance", "pose_tolerance"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be non-negative, got {getattr(self, name)}")


DEFAULT_POLICY = ObservationPolicy()


@dataclass(frozen=True)
class ObservationReport:
    """Counts of one :func:`check_observations` call (valid views only).

    Attributes:
        views_checked: valid views checked.
        views_cleaned: valid views whose mask or depth was changed.
        depth_nonfinite_in_mask: mask pixels with NaN/inf depth, removed from the mask (depth set to
            0).
        depth_nonpositive_in_mask: mask pixels with depth ≤ 0, removed from the mask (depth set to
            0).
        depth_nonfinite_outside_mask: pixels outside the mask with NaN/inf depth, set to 0.
    """

    views_checked: int = 0
    views_cleaned: int = 0
    depth_nonfinite_in_mask: int = 0
    depth_nonpositive_in_mask: int = 0
    depth_nonfinite_outside_mask: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counts by name (for ``LightningModule.log_dict``)."""
        return asdict(self)


# per-view problems: (name, field, description); the order of the rows of ``problems`` in
# check_observations
_PROBLEMS = (
    ("intrinsics_nonfinite", "intrinsics", "contains NaN or inf"),
    (
        "intrinsics_form",
        "intrinsics",
        "is not a pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0 "
        "(non-invertible or not OpenCV)",
    ),
    ("pose_nonfinite", "cam_to_world", "contains NaN or inf"),
    ("pose_last_row", "cam_to_world", "last row is not [0, 0, 0, 1]"),
    ("pose_rotation", "cam_to_world", "rotation part is not orthonormal"),
    ("pose_reflection", "cam_to_world", "rotation part is a reflection"),
    ("depth_fraction", "depth", "has NaN/inf or non-positive depth at too many mask pixels"),
    (
        "mask_empty",
        "mask",
        "is empty in a valid view (the loop crops every view to its mask's box)",
    ),
    ("mask_emptied", "mask", "is empty once the pixels without a valid depth are removed"),
)


def sample_labels(batch: Mapping[str, object]) -> list[str]:
    """A name per sample of a collated batch, from whichever of ``key``, ``instance``,
    ``trajectory`` and ``view`` it carries, e.g. ``"procedural/chair/00003/seed0 (instance 3,
    trajectory 1)"``; ``"sample b"`` when it carries none of them."""
    count = len(batch["depth"])
    keys = batch.get("key")
    # one read-back per field, not per sample
    fields = {
        name: torch.as_tensor(batch[name]).reshape(-1).tolist()
        for name in ("instance", "trajectory", "view")
        if name in batch
    }
    labels = []
    for b in range(count):
        numbers = [f"{name} {int(values[b])}" for name, values in fields.items()]
        head = str(keys[b]) if keys is not None else f"sample {b}"
        labels.append(f"{head} ({', '.join(numbers)})" if numbers else head)
    return labels


class LazySampleLabels(Sequence):
    """:func:`sample_labels` of a batch, built at the first look-up (only errors and warnings look):
    pass it on the hot path, where building the names every batch would read the batch's tensors
    back each time."""

    def __init__(self, batch: Mapping[str, object]):
        self.batch, self.labels = batch, None

    def __len__(self) -> int:
        return len(self.batch["depth"])

    def __getitem__(self, index):
        if self.labels is None:
            self.labels = sample_labels(self.batch)
        return self.labels[index]


def check_batch(
    batch: Mapping[str, object], policy: ObservationPolicy = DEFAULT_POLICY
) -> tuple[dict[str, object], ObservationReport]:
    """:func:`check_observations` on a collated batch, named by :func:`sample_labels`.

    Accepts TransPoser's trajectories (``depth``, ``mask`` (B, K, H, W), ``intrinsics`` (B, K, 3,
    3), ``cam_to_world`` (B, K, 4, 4), optional ``view_valid`` (B, K)) and DeepDDF's single views
    (``depth``, ``mask`` (B, H, W), ``intrinsics`` (B, 3, 3), ``cam_to_world`` (B, 4, 4): checked as
    K = 1; pass ``ObservationPolicy(require_mask=False)`` there, a view that misses the object being
    a valid target).

    Returns:
        ``(batch, report)``: the batch itself when nothing changed, else a shallow copy with the
        cleaned ``depth`` and ``mask`` in the batch's own layout.
    """
    depth = batch["depth"]
    single = isinstance(depth, torch.Tensor) and depth.dim() == 3
    lift = (lambda t: t[:, None]) if single else (lambda t: t)
    valid = batch.get("view_valid")
    if valid is None:
        valid = torch.ones(
            depth.shape[:1] if single else depth.shape[:2], dtype=torch.bool, device=depth.device
        )
    views = Views(
        lift(depth),
        lift(batch["mask"]),
        lift(batch["intrinsics"]),
        lift(batch["cam_to_world"]),
        lift(valid),
    )
    checked, report = check_observations(views, LazySampleLabels(batch), policy)
    if checked is views:
        return batch, report
    cleaned = dict(batch)
    cleaned["depth"], cleaned["mask"] = (
        (checked.depth[:, 0], checked.mask[:, 0]) if single else (checked.depth, checked.mask)
    )
    return cleaned, report


def _check_layout(views: Views, samples: Sequence[str] | None) -> None:
    """Shapes and dtypes. Raises ``ValueError`` naming the field and the expected shape."""
    depth = views.depth
    if not isinstance(depth, torch.Tensor) or depth.dim() != 4 or not depth.is_floating_point():
        got = tuple(depth.shape) if isinstance(depth, torch.Tensor) else type(depth).__name__
        dtype = depth.dtype if isinstance(depth, torch.Tensor) else ""
        raise ValueError(
            f"observation field 'depth' must be a floating (B, K, H, W) tensor, got {dtype} {got}"
        )
    batch, count, height, width = depth.shape
    expected = {
        "mask": (batch, count, height, width),
        "intrinsics": (batch, count, 3, 3),
        "cam_to_world": (batch, count, 4, 4),
        "valid": (batch, count),
    }
    for name, shape in expected.items():
        value = getattr(views, name)
        got = tuple(value.shape) if isinstance(value, torch.Tensor) else type(value).__name__
        if not isinstance(value, torch.Tensor) or tuple(value.shape) != shape:
            letters = {
                "mask": "(B, K, H, W)",
                "intrinsics": "(B, K, 3, 3)",
                "cam_to_world": "(B, K, 4, 4)",
                "valid": "(B, K)",
            }[name]
            raise ValueError(
                f"observation field {name!r} must have shape {letters} = {shape} (depth is "
                f"{tuple(depth.shape)}), got {got}"
            )
        if name in ("mask", "valid") and value.dtype != torch.bool:
            raise ValueError(f"observation field {name!r} must be bool, got {value.dtype}")
        if name in ("intrinsics", "cam_to_world") and not value.is_floating_point():
            raise ValueError(f"observation field {name!r} must be floating, got {value.dtype}")
    if samples is not None and len(samples) != batch:
        raise ValueError(f"samples: {len(samples)} names for a batch of B = {batch} samples")


def _name(samples: Sequence[str] | None, b: int) -> str:
    return f"sample {samples[b]!r}" if samples is not None else f"sample {b}"


def check_observations(
    views: Views, samples: Sequence[str] | None = None, policy: ObservationPolicy = DEFAULT_POLICY
) -> tuple[Views, ObservationReport]:
    """Check and clean a batch's observations before the estimation loop (policy: the module
    docstring).

    Args:
        views: the batch's :class:`~estimation.loop.Views` (B, K, ·).
        samples: B names used in messages (:func:`sample_labels` builds them from a batch); default
            ``"sample b"``.
        policy: thresholds (:class:`ObservationPolicy`).

    Returns:
        ``(views, report)``: the views with invalid mask pixels removed and non-finite depth set to
        0 (the same tensors where nothing changed; padded views untouched), and the counts.

    Raises:
        ValueError: naming the sample, view and field of every problem found (wrong shapes: the
            field and its expected shape).
    """
    _check_layout(views, samples)
    depth, mask, valid = views.depth, views.mask, views.valid

    # depth: counted per view over all pixels (few passes over the images), then zeroed for padded
    # views
    nonfinite = ~torch.isfinite(depth)
    mask_pixels = mask.sum(dim=(-2, -1))
    n_nonfinite_all = nonfinite.sum(dim=(-2, -1))
    n_nonfinite = (nonfinite & mask).sum(dim=(-2, -1)) * valid
    n_nonpositive = (mask & (depth <= 0) & ~nonfinite).sum(
        dim=(-2, -1)
    ) * valid  # −inf counts as non-finite
    n_outside = (n_nonfinite_all * valid) - n_nonfinite
    n_invalid = n_nonfinite + n_nonpositive
    too_many = n_invalid > policy.max_invalid_depth_fraction * mask_pixels
    empty = mask_pixels == 0
    emptied = (n_invalid == mask_pixels) & ~empty

    # intrinsics: finite pinhole [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0
    k = views.intrinsics
    k_finite = torch.isfinite(k).all(dim=(-2, -1))
    fixed = torch.stack([k[..., 1, 0], k[..., 2, 0], k[..., 2, 1], k[..., 2, 2] - 1], dim=-1)
    k_form = (
        (fixed.abs() <= policy.intrinsics_tolerance).all(dim=-1)
        & (k[..., 0, 0] > 0)
        & (k[..., 1, 1] > 0)
    )

    # poses: finite, last row [0, 0, 0, 1], orthonormal proper rotation
    pose = views.cam_to_world
    p_finite = torch.isfinite(pose).all(dim=(-2, -1))
    last_row = pose[..., 3, :] - pose.new_tensor([0.0, 0.0, 0.0, 1.0])
    p_row = (last_row.abs() <= policy.pose_tolerance).all(dim=-1)
    rotation = pose[..., :3, :3]
    gram_error = rotation.transpose(-1, -2) @ rotation - torch.eye(
        3, dtype=pose.dtype, device=pose.device
    )
    gram_error = gram_error.abs().amax(dim=(-2, -1))
    p_orthonormal = gram_error <= policy.rotation_tolerance
    determinant = (
        torch.linalg.cross(rotation[..., 0], rotation[..., 1], dim=-1).mul(rotation[..., 2]).sum(-1)
    )
    p_proper = determinant > 0

    require = torch.full_like(empty, policy.require_mask)
    # (P, B, K)
    bad = (
        torch.stack(
            [
                ~k_finite,
                k_finite & ~k_form,
                ~p_finite,
                p_finite & ~p_row,
                p_finite & p_row & ~p_orthonormal,
                p_finite & p_row & p_orthonormal & ~p_proper,
                too_many,
                empty & require,
                emptied & ~too_many & require,
            ]
        )
        & valid
    )
    no_valid_view = ~valid.any(dim=1)  # (B,)
    cleaned = (n_invalid + n_outside) > 0
    summary = torch.stack(
        [
            (bad.any() | no_valid_view.any()).long(),
            valid.sum(),
            (cleaned & valid).sum(),
            n_nonfinite.sum(),
            n_nonpositive.sum(),
            n_outside.sum(),
        ]
    ).tolist()  # the one sync
    failed, views_checked, views_cleaned, total_nonfinite, total_nonpositive, total_outside = (
        int(x) for x in summary
    )
    if failed:
        _raise(
            bad,
            no_valid_view,
            samples,
            policy,
            dict(
                mask_pixels=mask_pixels,
                n_nonfinite=n_nonfinite,
                n_nonpositive=n_nonpositive,
                gram_error=gram_error,
                determinant=determinant,
                k=k,
                last_row=last_row,
            ),
        )
    report = ObservationReport(
        views_checked, views_cleaned, total_nonfinite, total_nonpositive, total_outside
    )
    if views_cleaned == 0:
        return views, report
    checked = valid[:, :, None, None]
    drop = mask & (nonfinite | (depth <= 0)) & checked
    clean_mask = mask & ~drop
    clean_depth = torch.where(drop | (nonfinite & checked), torch.zeros_like(depth), depth)
    _warn(cleaned & valid, samples, n_nonfinite, n_nonpositive, n_outside, mask_pixels, report)
    return Views(clean_depth, clean_mask, views.intrinsics, views.cam_to_world, valid), report


def _raise(
    bad: torch.Tensor,
    no_valid_view: torch.Tensor,
    samples: Sequence[str] | None,
    policy: ObservationPolicy,
    details: dict[str, torch.Tensor],
) -> None:
    """Raise one ``ValueError`` that names every problem's sample, view and field."""
    lines = [
        f"{_name(samples, b)}, field 'valid': no valid view (every sample needs at least one)"
        for b in no_valid_view.nonzero().flatten().tolist()
    ]
    for p, b, v in sorted(bad.nonzero().tolist(), key=lambda pbv: (pbv[1], pbv[2], pbv[0])):
        name, field, description = _PROBLEMS[p]
        extra = ""
        if name == "depth_fraction":
            total = int(details["mask_pixels"][b, v])
            nonfinite, nonpositive = (
                int(details["n_nonfinite"][b, v]),
                int(details["n_nonpositive"][b, v]),
            )
            extra = (
                f": {nonfinite + nonpositive} of {total} mask pixels ({nonfinite} NaN/inf, "
                f"{nonpositive} ≤ 0), above max_invalid_depth_fraction "
                f"{policy.max_invalid_depth_fraction}"
            )
        elif name == "mask_emptied":
            pixels = int(details["mask_pixels"][b, v])
            extra = f" ({pixels} mask pixels, none with a finite positive depth)"
        elif name == "pose_rotation":
            extra = (
                f" (max |RᵀR − I| = {float(details['gram_error'][b, v]):.3g} > rotation_tolerance "
                f"{policy.rotation_tolerance})"
            )
        elif name == "pose_reflection":
            extra = f" (det R = {float(details['determinant'][b, v]):.3g})"
        elif name == "pose_last_row":
            row = (
                details["last_row"][b, v] + details["last_row"].new_tensor([0.0, 0.0, 0.0, 1.0])
            ).tolist()
            extra = f" (got {[round(x, 6) for x in row]})"
        elif name == "intrinsics_form":
            extra = f" (got {[[round(x, 6) for x in r] for r in details['k'][b, v].tolist()]})"
        lines.append(f"{_name(samples, b)}, view {v}, field {field!r}: {description}{extra}")
    listed = lines[:MAX_LISTED]
    if len(lines) > MAX_LISTED:
        listed.append(f"… and {len(lines) - MAX_LISTED} more problems")
    raise ValueError("invalid observations (before the estimation loop):\n  " + "\n  ".join(listed))


def _warn(
    cleaned: torch.Tensor,
    samples: Sequence[str] | None,
    n_nonfinite: torch.Tensor,
    n_nonpositive: torch.Tensor,
    n_outside: torch.Tensor,
    mask_pixels: torch.Tensor,
    report: ObservationReport,
) -> None:
    """One warning per call: the counts, and the first views cleaned by name."""
    places = cleaned.nonzero().tolist()
    listed = [
        f"{_name(samples, b)}, view {v}: depth {int(n_nonfinite[b, v])} NaN/inf and "
        f"{int(n_nonpositive[b, v])} ≤ 0 of {int(mask_pixels[b, v])} mask pixels, "
        f"{int(n_outside[b, v])} NaN/inf outside the mask"
        for b, v in places[:MAX_LISTED]
    ]
    if len(places) > MAX_LISTED:
        listed.append(f"… and {len(places) - MAX_LISTED} more views")
    logger.warning(
        "observations cleaned in %d views: %d mask pixels with NaN/inf depth and %d with depth ≤ "
        "0 removed from the mask (their depth set to 0), %d NaN/inf depths outside the mask set "
        "to 0:\n  %s",
        report.views_cleaned,
        report.depth_nonfinite_in_mask,
        report.depth_nonpositive_in_mask,
        report.depth_nonfinite_outside_mask,
        "\n  ".join(listed),
    )
