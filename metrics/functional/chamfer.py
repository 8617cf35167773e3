"""Chamfer distance and F-score between point clouds, normalised by object scale, with an exact
search.

Definition (``squared=True``, the default, as DeepSDF and the paper report it): for a predicted
cloud ``P`` and a ground-truth cloud ``G``, both first divided by the object scale ``σ``,

    CD(P, G) = mean_{p∈P} min_{g∈G} ‖p − g‖²  +  mean_{g∈G} min_{p∈P} ‖g − p‖²

i.e. the mean squared nearest-neighbour distance in each direction, summed over the two directions
(not averaged). ``squared=False`` uses the distances instead of their squares. The scale ``σ`` is by
default the diagonal of the ground-truth cloud's axis-aligned bounding box (so a squared Chamfer
distance of raw clouds is divided by ``σ²``); a per-sample ``scale`` tensor can be given instead.
The paper reports the squared, normalised value ×10⁻³.

F-score at threshold ``τ`` (in the same normalised units): precision = fraction of ``P`` within
``τ`` of ``G``, recall = fraction of ``G`` within ``τ`` of ``P``, ``F = 2·precision·recall /
(precision + recall)`` (0 when both are 0).

**Nearest-neighbour search** (``search=``). Both searches are exact: they find the neighbour whose
float64 distance, computed from coordinate differences, is smallest (among candidates at equal
distance either may be returned, which does not change the distance):

- ``"kdtree"`` (what ``"auto"`` picks for CPU tensors): ``scipy.spatial.cKDTree`` on float64 copies
  of the clouds, ``torch.get_num_threads()`` query threads. Memory O(N + M); ``chunk_size`` is not
  used.
- ``"blocks"`` (what ``"auto"`` picks on other devices, so that the clouds stay on the GPU): blocks
  of ``min(chunk_size, N) × min(chunk_size, M)`` distances (float64; float32 on MPS, which has no
  float64) computed from coordinate differences (``torch.cdist`` without its matrix-product
  shortcut), with a running minimum. Extra memory: one block, ``8 · min(chunk_size, N) ·
  min(chunk_size, M)`` bytes (8 MB at the default 1024), whatever the cloud sizes.

Why not the expansion ``‖p − g‖² = ‖p‖² − 2⟨p, g⟩ + ‖g‖²`` (a matrix product, which an earlier
version used in float32 with an exact re-check inside the best block only): its rounding error is
relative to the squared *coordinates*, not to the distance, so among near-duplicate points it picked
wrong neighbours (Chamfer distances off by tens of percent); see ``benchmarks/chamfer_speed.py``,
which keeps that algorithm as its timing baseline.

The search itself runs without gradients; the returned distance ``‖p − g*‖`` to the neighbour ``g*``
it found is then computed in the input dtype with autograd, so it is differentiable in both clouds.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch
from scipy.spatial import cKDTree

from metrics.functional._common import Reduction, check_choice, check_finite, reduce_values

PointsInput = torch.Tensor | Sequence[torch.Tensor]
"""A list of B clouds (N_i, 3), or a padded (B, N, 3) tensor with optional lengths (B,)."""

Search = Literal["auto", "kdtree", "blocks"]
SEARCHES = ("auto", "kdtree", "blocks")

DEFAULT_CHUNK_SIZE = 1024


def block_shape(
    num_points: int, num_reference: int, chunk_size: int = DEFAULT_CHUNK_SIZE
) -> tuple[int, int]:
    """Rows × columns of one block of the ``"blocks"`` search: ``min(chunk_size, N) ×
    min(chunk_size, M)``.

    Example:
        >>> block_shape(2910, 2910, chunk_size=10**6)
        (2910, 2910)
    """
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be positive, got {chunk_size}")
    return max(1, min(chunk_size, num_points)), max(1, min(chunk_size, num_reference))


def _resolve_search(search: Search, device: torch.device) -> str:
    check_choice(search, SEARCHES, "search")
    if search == "auto":
        return "kdtree" if device.type == "cpu" else "blocks"
    return search


def _kdtree_indices(points: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """Exact nearest neighbours by a float64 k-d tree on the host."""
    queries = points.detach().to("cpu", torch.float64).numpy()
    candidates = reference.detach().to("cpu", torch.float64).numpy()
    _, index = cKDTree(candidates).query(queries, k=1, workers=max(1, torch.get_num_threads()))
    return torch.from_numpy(np.asarray(index, dtype=np.int64)).to(points.device)


def _block_indices(points: torch.Tensor, reference: torch.Tensor, chunk_size: int) -> torch.Tensor:
    """Exact nearest neighbours by blocks of direct-difference distances, on the clouds' device."""
    rows, columns = block_shape(len(points), len(reference), chunk_size)
    dtype = torch.float32 if points.device.type == "mps" else torch.float64
    queries, candidates = points.detach().to(dtype), reference.detach().to(dtype)
    nearest = torch.empty(len(points), dtype=torch.long, device=points.device)
    for start in range(0, len(points), rows):
        block = queries[start : start + rows]
        best = torch.full((len(block),), torch.inf, dtype=dtype, device=points.device)
        best_index = torch.zeros(len(block), dtype=torch.long, device=points.device)
        for offset in range(0, len(reference), columns):
            distances = torch.cdist(
                block,
                candidates[offset : offset + columns],
                compute_mode="donot_use_mm_for_euclid_dist",
            )
            value, index = distances.min(1)
            better = value < best
            best = torch.where(better, value, best)
            best_index = torch.where(better, index + offset, best_index)
        nearest[start : start + rows] = best_index
    return nearest


def nearest_neighbor_indices(
    points: torch.Tensor,
    reference: torch.Tensor,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    search: Search = "auto",
) -> torch.Tensor:
    """Index into ``reference`` (M, 3) of the exact nearest neighbour of each of ``points`` (N, 3).

    ``search``: ``"auto"`` (k-d tree for CPU tensors, blocks elsewhere), ``"kdtree"`` or
    ``"blocks"`` (module docstring); ``chunk_size`` bounds the blocks of the ``"blocks"`` search.

    Returns:
        (N,) long tensor on the points' device. No gradient.
    """
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be positive, got {chunk_size}")
    if len(reference) == 0:
        raise ValueError(
            "the reference cloud is empty: a nearest neighbour needs at least one point"
        )
    method = _resolve_search(search, points.device)
    if len(points) == 0:
        return torch.zeros(0, dtype=torch.long, device=points.device)
    with torch.no_grad():
        if method == "kdtree":
            return _kdtree_indices(points, reference)
        return _block_indices(points, reference, chunk_size)


def nearest_neighbor_distance(
    points: torch.Tensor,
    reference: torch.Tensor,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    search: Search = "auto",
) -> torch.Tensor:
    """Euclidean distance from each of ``points`` (N, 3) to its nearest neighbour in ``reference``
    (M, 3).

    The neighbour is found exactly by :func:`nearest_neighbor_indices` (``search``, ``chunk_size``:
    see there); the distance to it is then computed in the input dtype, differentiable in both
    clouds.

    Returns:
        (N,) distances, in the units of the input.

    Example:
        >>> nearest_neighbor_distance(torch.tensor([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]),
        ...                           torch.tensor([[0.0, 0.0, 1.0], [4.0, 0.0, 0.0]]))
        tensor([1., 1.])
    """
    nearest = nearest_neighbor_indices(points, reference, chunk_size, search)
    return torch.linalg.vector_norm(points - reference[nearest], dim=-1)


def _as_point_list(
    points: PointsInput, lengths: torch.Tensor | None, name: str
) -> list[torch.Tensor]:
    """Checked list of (N_i, 3) clouds from a list or a padded (B, N, 3) tensor with lengths
    (B,)."""
    if isinstance(points, torch.Tensor):
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"{name}: a padded batch must be (B, N, 3), got {tuple(points.shape)}")
        if lengths is None:
            clouds = list(points)
        else:
            if lengths.shape != (len(points),):
                raise ValueError(
                    f"{name}_lengths must be ({len(points)},), got {tuple(lengths.shape)}"
                )
            if ((lengths < 0) | (lengths > points.shape[1])).any():
                raise ValueError(
                    f"{name}_lengths must be in [0, {points.shape[1]}], got {lengths.tolist()}"
                )
            clouds = [cloud[: int(n)] for cloud, n in zip(points, lengths, strict=True)]
    else:
        if lengths is not None:
            raise ValueError(
                f"{name}_lengths is only for padded tensors; a list of clouds has its own sizes"
            )
        clouds = list(points)
    for i, cloud in enumerate(clouds):
        if cloud.ndim != 2 or cloud.shape[-1] != 3:
            raise ValueError(f"{name}[{i}] must be (N, 3), got {tuple(cloud.shape)}")
        if len(cloud) == 0:
            raise ValueError(
                f"{name}[{i}] is empty: a Chamfer distance needs at least one point per cloud"
            )
        check_finite(cloud, f"{name}[{i}]")
    return clouds


def _object_scales(
    target: list[torch.Tensor], scale: torch.Tensor | None, normalize: bool
) -> list[torch.Tensor | None]:
    """Per-sample divisor: ``scale`` if given, else the target's bbox diagonal, or ``None`` (raw
    units)."""
    if scale is not None:
        if not normalize:
            raise ValueError("scale was given with normalize=False; drop one of them")
        if scale.shape != (len(target),):
            raise ValueError(
                f"scale must be ({len(target)},), one per sample, got {tuple(scale.shape)}"
            )
        check_finite(scale, "scale")
        if (scale <= 0).any():
            raise ValueError("scale must be positive")
        return list(scale)
    if not normalize:
        return [None] * len(target)
    diagonals = [torch.linalg.vector_norm(cloud.amax(0) - cloud.amin(0)) for cloud in target]
    for i, diagonal in enumerate(diagonals):
        if diagonal <= 0:
            raise ValueError(
                f"target[{i}] has a zero bounding-box diagonal; pass scale= to normalise it"
            )
    return diagonals


def bidirectional_distances(
    preds: PointsInput,
    target: PointsInput,
    *,
    preds_lengths: torch.Tensor | None = None,
    target_lengths: torch.Tensor | None = None,
    scale: torch.Tensor | None = None,
    normalize: bool = True,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    search: Search = "auto",
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Nearest-neighbour distances both ways between normalised cloud pairs.

    Args:
        preds, target: B clouds each, as a list of (N_i, 3) tensors or a padded (B, N, 3) tensor.
        preds_lengths, target_lengths: (B,) valid points per padded cloud (padded input only).
        scale: (B,) positive divisor per sample; by default (``normalize=True``) the ground-truth
            cloud's bounding-box diagonal. ``normalize=False`` keeps raw units.
        chunk_size: block size of the ``"blocks"`` search (one block of ``min(chunk_size, N) ×
            min(chunk_size, M)`` float64 distances at a time); not used by the k-d tree.
        search: ``"auto"`` (k-d tree on the CPU, blocks elsewhere), ``"kdtree"`` or ``"blocks"``;
            both exact (module docstring).

    Returns:
        Per sample ``(d_pred_to_target (N_i,), d_target_to_pred (M_i,))``, Euclidean, normalised
        units.

    Raises:
        ValueError: for empty clouds, NaN/inf, mismatched batch sizes, shapes or scales.
    """
    preds_list = _as_point_list(preds, preds_lengths, "preds")
    target_list = _as_point_list(target, target_lengths, "target")
    if len(preds_list) != len(target_list):
        raise ValueError(
            f"preds has {len(preds_list)} clouds and target {len(target_list)}; they must match"
        )
    pairs = []
    for p, g, sigma in zip(
        preds_list, target_list, _object_scales(target_list, scale, normalize), strict=True
    ):
        if sigma is not None:
            p, g = p / sigma, g / sigma
        pairs.append(
            (
                nearest_neighbor_distance(p, g, chunk_size, search),
                nearest_neighbor_distance(g, p, chunk_size, search),
            )
        )
    return pairs


def chamfer_from_distances(
    distances: tuple[torch.Tensor, torch.Tensor], squared: bool = True
) -> torch.Tensor:
    """Chamfer distance (scalar) of one pair from its two nearest-neighbour distance vectors."""
    forward, backward = distances
    if squared:
        forward, backward = forward.pow(2), backward.pow(2)
    return forward.mean() + backward.mean()


def f_score_from_distances(
    distances: tuple[torch.Tensor, torch.Tensor], threshold: float
) -> torch.Tensor:
    """F-score (scalar in [0, 1]) of one pair from its two nearest-neighbour distance vectors."""
    forward, backward = distances
    precision = (forward <= threshold).to(forward.dtype).mean()
    recall = (backward <= threshold).to(backward.dtype).mean()
    total = precision + recall
    return torch.where(total > 0, 2 * precision * recall / total.clamp_min(1e-12), total)


def chamfer_distance(
    preds: PointsInput,
    target: PointsInput,
    *,
    squared: bool = True,
    preds_lengths: torch.Tensor | None = None,
    target_lengths: torch.Tensor | None = None,
    scale: torch.Tensor | None = None,
    normalize: bool = True,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    search: Search = "auto",
    reduction: Reduction = "mean",
) -> torch.Tensor:
    """Bidirectional Chamfer distance between predicted and ground-truth clouds (module docstring).

    Args: as :func:`bidirectional_distances`, plus ``squared`` (mean squared NN distances, the
    default) and ``reduction`` (``"mean"`` / ``"median"`` → scalar, ``"none"`` → (B,)).

    Example:
        >>> preds = [torch.tensor([[0.0, 0.0, 0.0]]),
        ...          torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 2.0]])]
        >>> target = [torch.tensor([[0.0, 0.0, 1.0]]),
        ...           torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 4.0]])]
        >>> chamfer_distance(preds, target, normalize=False, reduction="none")
        tensor([2., 4.])
        >>> chamfer_distance(preds, target, scale=torch.tensor([1.0, 2.0]), reduction="none")
        tensor([2., 1.])
    """
    pairs = bidirectional_distances(
        preds,
        target,
        preds_lengths=preds_lengths,
        target_lengths=target_lengths,
        scale=scale,
        normalize=normalize,
        chunk_size=chunk_size,
        search=search,
    )
    return reduce_values(
        torch.stack([chamfer_from_distances(pair, squared) for pair in pairs]), reduction
    )


def f_score(
    preds: PointsInput,
    target: PointsInput,
    threshold: float,
    *,
    preds_lengths: torch.Tensor | None = None,
    target_lengths: torch.Tensor | None = None,
    scale: torch.Tensor | None = None,
    normalize: bool = True,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    search: Search = "auto",
    reduction: Reduction = "mean",
) -> torch.Tensor:
    """F-score at ``threshold`` (normalised units) between predicted and ground-truth clouds.

    Args: as :func:`chamfer_distance`, with the distance ``threshold`` instead of ``squared``.

    Example:
        >>> preds = [torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 5.0]])]
        >>> target = [torch.tensor([[0.0, 0.0, 0.1]])]
        >>> f_score(preds, target, threshold=0.5, normalize=False)  # precision 1/2, recall 1
        tensor(0.6667)
    """
    pairs = bidirectional_distances(
        preds,
        target,
        preds_lengths=preds_lengths,
        target_lengths=target_lengths,
        scale=scale,
        normalize=normalize,
        chunk_size=chunk_size,
        search=search,
    )
    return reduce_values(
        torch.stack([f_score_from_distances(pair, threshold) for pair in pairs]), reduction
    )
