"""The 7-D viewing condition of a view, TransPoser's camera positional encoding input (main text
"TransPoser")."""

from __future__ import annotations

import math

import torch
from torch.nn import functional as F

VIEW_CONDITION_DIM = 7
"""Camera position in the object frame (3), unit direction to the 2-D box centre (3), diagonal ratio
(1)."""


def view_condition(
    intrinsics: torch.Tensor,
    cam_to_obj: torch.Tensor,
    image_size: tuple[int, int],
    box: torch.Tensor,
    direction_frame: str = "camera",
) -> torch.Tensor:
    """The 7-D viewing condition of a view (main text "TransPoser"; docs/paper_map.md).

    ``[c (3), r (3), ρ (1)]`` with

    - ``c``: the camera centre in the (estimated) object frame, ``T_obj_cam``'s translation. Build
      ``cam_to_obj = invert_affine(sim3_matrix(R, s, p)) @ T_world_cam`` from the current estimate,
      so the frame is the one the surface maps use (divided by the estimated scale).
    - ``r``: the unit ray from the camera centre through the centre of the 2-D box — in the camera
      frame by default (it then records where in the image the crop was, which the crop itself has
      lost; the object-frame alternative, ``direction_frame="object"``, is nearly ``−c/|c|`` when
      the box is centred on the object and so adds little).
    - ``ρ``: ``|image diagonal| / |box diagonal|`` = ``hypot(W, H) / hypot(u_max − u_min, v_max −
      v_min)``, the zoom of the crop to 128² (1 for a box covering the whole image).

    Args:
        intrinsics: (..., 3, 3) ``K`` of the full image. cam_to_obj: (..., 4, 4) ``T_obj_cam``
            (affine).
        image_size: ``(H, W)`` of the full image, in pixels.
        box: (..., 4) ``(u_min, v_min, u_max, v_max)`` in pixels, pixel centres at integers (see
            :func:`mask_box`).
        direction_frame: ``"camera"`` or ``"object"``.

    Returns:
        (..., 7).

    Raises:
        ValueError: for a non-finite box or one without positive width and height, or a bad frame
            name.
    """
    if direction_frame not in ("camera", "object"):
        raise ValueError(f"direction_frame must be 'camera' or 'object', got {direction_frame!r}")
    width, height = box[..., 2] - box[..., 0], box[..., 3] - box[..., 1]
    if not torch.isfinite(box).all() or not ((width > 0) & (height > 0)).all():
        raise ValueError("view_condition: box must be finite with u_max > u_min and v_max > v_min")
    centre = torch.stack(
        [(box[..., 0] + box[..., 2]) / 2, (box[..., 1] + box[..., 3]) / 2, torch.ones_like(width)],
        dim=-1,
    )
    batch = torch.broadcast_shapes(intrinsics.shape[:-2], centre.shape[:-1])
    ray = torch.linalg.solve(intrinsics.expand(*batch, 3, 3), centre.expand(*batch, 3)[..., None])[
        ..., 0
    ]
    if direction_frame == "object":
        ray = (cam_to_obj[..., :3, :3] @ ray[..., None])[..., 0]
    ray = F.normalize(ray, dim=-1)
    ratio = math.hypot(image_size[0], image_size[1]) / torch.hypot(width, height)
    position = cam_to_obj[..., :3, 3]
    batch = torch.broadcast_shapes(position.shape[:-1], ray.shape[:-1], ratio.shape)
    return torch.cat(
        [position.expand(*batch, 3), ray.expand(*batch, 3), ratio.expand(batch)[..., None]], dim=-1
    )
