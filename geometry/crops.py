"""2-D boxes of masks and crops to them: TransPoser's inputs are cropped to the observed object's
box.

Pixel centres are at integer coordinates (docs/conventions.md): a mask covering columns ``u0 … u1``
spans ``[u0 − 0.5, u1 + 0.5]``; the full image is ``[-0.5, W − 0.5] × [-0.5, H − 0.5]``.
"""

from __future__ import annotations

import torch
from kornia.geometry.transform import crop_and_resize


def mask_box(mask: torch.Tensor) -> torch.Tensor:
    """The tight 2-D box of a mask in the convention :func:`view_condition` expects.

    Pixel centres are at integer coordinates (docs/conventions.md), so a mask covering columns
    ``u0 … u1`` spans ``[u0 − 0.5, u1 + 0.5]``; the full image is ``[-0.5, W − 0.5] × [-0.5, H −
    0.5]``.

    Args:
        mask: (..., H, W) bool.

    Returns:
        (..., 4) ``(u_min, v_min, u_max, v_max)`` in pixels.

    Raises:
        ValueError: if any mask is empty (its box is undefined).
    """
    columns, rows = mask.any(dim=-2), mask.any(dim=-1)  # (..., W), (..., H)
    if not columns.any(dim=-1).all():
        raise ValueError("mask_box: an empty mask has no bounding box")

    def first_last(occupied: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        size = occupied.shape[-1]
        first = occupied.to(torch.uint8).argmax(dim=-1)
        last = size - 1 - occupied.flip(-1).to(torch.uint8).argmax(dim=-1)
        return first, last

    u0, u1 = first_last(columns)
    v0, v1 = first_last(rows)
    box = torch.stack([u0, v0, u1, v1], dim=-1).to(torch.get_default_dtype())
    return box + box.new_tensor([-0.5, -0.5, 0.5, 0.5])


def crop_to_boxes(images: torch.Tensor, boxes: torch.Tensor, size: int) -> torch.Tensor:
    """(N, C, H, W) images cropped to (N, 4) ``(u_min, v_min, u_max, v_max)`` boxes
    (:func:`mask_box`'s convention) and resampled bilinearly to (N, C, size, size): the box corners
    map to the output's corner pixel centres (kornia's ``crop_and_resize``, which warps by the
    corners' homography; its ``align_corners`` flag does not change the result), so the border rows
    and columns sample the box edge, half a pixel outside the mask, and outside the image the
    sampled values are 0."""
    u0, v0, u1, v1 = boxes.unbind(-1)
    corners = torch.stack(
        [
            torch.stack([u0, v0], -1),
            torch.stack([u1, v0], -1),
            torch.stack([u1, v1], -1),
            torch.stack([u0, v1], -1),
        ],
        dim=1,
    )
    return crop_and_resize(images, corners, (size, size), mode="bilinear", align_corners=True)


def crop_support(boxes: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """(N, H, W) bool: the pixels :func:`crop_to_boxes` reads for (N, 4) ``boxes``, i.e. those
    within one pixel of each box (bilinear sampling of a point in the box reads the pixel centres
    around it). An image that is zero outside this support crops to the same values as the full
    image."""
    u = torch.arange(width, device=boxes.device, dtype=boxes.dtype)
    v = torch.arange(height, device=boxes.device, dtype=boxes.dtype)
    u0, v0, u1, v1 = (side[:, None] for side in boxes.unbind(-1))
    columns = (u >= u0 - 1.0) & (u <= u1 + 1.0)  # (N, W)
    rows = (v >= v0 - 1.0) & (v <= v1 + 1.0)  # (N, H)
    return rows[:, :, None] & columns[:, None, :]
