"""The paper's frame selection for real scans (supplement, "Details of Experiments with Real Data").

The paper: "As the camera moves every 50 cm, we select a frame from the segment such that it
captures the target as large as possible, and add it as the new observation." What is done here:

- **Travel**: the frames are in temporal order (already filtered to those with valid poses); frame
  ``i`` has travelled ``d_i = Σ_{j ≤ i} |c_j − c_{j−1}|`` (``d_0 = 0``), the camera centres ``c``
  summed along consecutive frames, in the scan's units (metres).
- **Segments**: segment ``k`` holds the frames with ``k·L ≤ d_i < (k+1)·L`` (``L`` =
  ``segment_length``, 0.5 m); a frame exactly at ``k·L`` starts segment ``k``. A camera standing
  still stays in one segment.
- **Pick**: in each segment, among the frames whose object mask has at least ``min_pixels`` pixels,
  the one with the most pixels (ties: the earliest). A segment without such a frame gives nothing.

:func:`training_frames` then draws the paper's 5 observations of one training sample from the
selected frames. Everything is numpy; randomness comes only from the ``numpy.random.Generator``
passed in.
"""

from __future__ import annotations

import numpy as np
import torch


def _as_numpy(values) -> np.ndarray:
    if isinstance(values, torch.Tensor):
        values = values.detach().cpu().numpy()
    return np.asarray(values)


def select_frames(
    camera_positions, mask_pixels, segment_length: float = 0.5, min_pixels: int = 1
) -> list[int]:
    """One frame per ``segment_length`` of camera travel: the one that sees the object largest.

    Args:
        camera_positions: (N, 3) tensor or array, the camera centres of N frames in temporal order
            (world frame).
        mask_pixels: (N,) the number of object-mask pixels of each frame.
        segment_length: ``L``, the camera travel per segment (0.5 m in the paper), positive.
        min_pixels: the fewest mask pixels of a frame that counts as seeing the object (at least 1).

    Returns:
        The picked frames' indices into the inputs, in temporal order (at most one per segment).

    Raises:
        ValueError: for inputs of the wrong shape or unequal length, non-finite positions, negative
            pixel counts, a non-positive ``segment_length`` or ``min_pixels < 1``.
    """
    positions = _as_numpy(camera_positions).astype(np.float64)
    pixels = _as_numpy(mask_pixels)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise ValueError(f"camera_positions must have shape (N, 3), got {positions.shape}")
    if pixels.shape != (len(positions),):
        raise ValueError(
            f"mask_pixels must have shape ({len(positions)},) like camera_positions, got "
            f"{pixels.shape}"
        )
    if not np.isfinite(positions).all():
        raise ValueError("camera_positions contains NaN or inf")
    if (pixels < 0).any():
        raise ValueError("mask_pixels must be non-negative")
    if not (np.isfinite(segment_length) and segment_length > 0):
        raise ValueError(f"segment_length must be positive and finite, got {segment_length}")
    if min_pixels < 1:
        raise ValueError(f"min_pixels must be at least 1, got {min_pixels}")
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    travelled = np.concatenate([np.zeros(1), np.cumsum(steps)])
    segment = np.floor(travelled / segment_length).astype(np.int64)
    visible = np.flatnonzero(pixels >= min_pixels)
    # order the visible frames by segment, then most pixels, then time: the first of each segment is
    # its pick
    order = visible[np.lexsort((visible, -pixels[visible], segment[visible]))]
    _, first = np.unique(segment[order], return_index=True)
    return order[first].tolist()  # segments grow with time, so this is temporal order


def training_frames(selected: list[int], count: int, generator: np.random.Generator) -> list[int]:
    """``count`` of the selected frames (5 in the paper), drawn uniformly without replacement.

    Args:
        selected: frame indices in temporal order (increasing), as :func:`select_frames` returns
            them.
        count: how many to draw, at least 1.
        generator: the source of randomness.

    Returns:
        The drawn frames in temporal order. With ``count`` or fewer selected frames, all of them
        (nothing is drawn): the caller decides whether a sample with fewer observations is usable.

    Raises:
        ValueError: for ``count < 1`` or ``selected`` not increasing.
    """
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    if any(later <= earlier for earlier, later in zip(selected, selected[1:], strict=False)):
        raise ValueError(f"selected must be increasing (temporal order), got {selected}")
    if len(selected) <= count:
        return list(selected)
    chosen = np.sort(generator.choice(len(selected), size=count, replace=False))
    return [selected[i] for i in chosen]
