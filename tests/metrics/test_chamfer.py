"""ChamferDistance / chamfer_distance / f_score against brute-force numpy, scipy's cdist and
cKDTree.

Both nearest-neighbour searches (``"kdtree"``, the CPU default, and ``"blocks"``, the default on
other devices, run here on the CPU) are checked against float64 brute force, including on clouds of
near-duplicate points where a float32 ``‖g‖² − 2⟨p, g⟩`` ranking picks wrong neighbours.
"""

import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist
from torch.profiler import ProfilerActivity, profile

from metrics import ChamferDistance
from metrics.functional import chamfer_distance, f_score, nearest_neighbor_distance
from metrics.functional.chamfer import DEFAULT_CHUNK_SIZE, block_shape, nearest_neighbor_indices

SEARCHES = ["kdtree", "blocks"]


def _clouds(sizes, seed: int = 0, offset: float = 0.0) -> list[torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    return [offset + torch.rand(n, 3, generator=generator, dtype=torch.float64) for n in sizes]


def _brute_force_chamfer(a: np.ndarray, b: np.ndarray, squared: bool, sigma: float) -> float:
    """Every pair's distance by a double loop over points, then the definition of the docstring."""
    a, b = a / sigma, b / sigma
    distance = np.array([[np.sqrt(((p - q) ** 2).sum()) for q in b] for p in a])
    if squared:
        distance = distance**2
    return distance.min(1).mean() + distance.min(0).mean()


def _diagonal(cloud: torch.Tensor) -> float:
    return float(np.linalg.norm(cloud.numpy().max(0) - cloud.numpy().min(0)))


@pytest.mark.parametrize("search", SEARCHES)
@pytest.mark.parametrize("chunk_size", [1, 7, 1024])
def test_nearest_neighbour_matches_kdtree(chunk_size, search):
    points, reference = _clouds([100, 53], 1)
    expected, _ = cKDTree(reference.numpy()).query(points.numpy())
    distance = nearest_neighbor_distance(points, reference, chunk_size=chunk_size, search=search)
    np.testing.assert_allclose(distance.numpy(), expected, rtol=1e-12)


@pytest.mark.parametrize("search", SEARCHES)
def test_nearest_neighbour_is_accurate_far_from_the_origin_in_float32(search):
    # 5 cm, 300 m away
    points, reference = (cloud.float() * 0.05 + 300.0 for cloud in _clouds([500, 400], 2))
    expected, _ = cKDTree(reference.double().numpy()).query(points.double().numpy())
    distance = nearest_neighbor_distance(points, reference, chunk_size=64, search=search)
    np.testing.assert_allclose(distance.numpy(), expected, rtol=1e-5)


def _near_duplicates(
    seed: int = 0, count: int = 1500, spacing: float = 1e-4
) -> tuple[torch.Tensor, torch.Tensor]:
    """float32 (points, reference): every reference point has a twin ``spacing`` away, stored far
    from it in the array (shuffled), and every query lies about ``spacing / 2`` from one of them."""
    generator = torch.Generator().manual_seed(seed)
    base = torch.rand(count, 3, generator=generator, dtype=torch.float64)
    twins = base + spacing * torch.randn(count, 3, generator=generator, dtype=torch.float64)
    reference = torch.cat([base, twins])[torch.randperm(2 * count, generator=generator)]
    points = reference + 0.5 * spacing * torch.randn(
        reference.shape, generator=generator, dtype=torch.float64
    )
    return points.float(), reference.float()


def _brute_force_nearest(points: torch.Tensor, reference: torch.Tensor) -> np.ndarray:
    """float64 distance to the nearest neighbour, from every pair's coordinate differences (scipy
    cdist)."""
    return cdist(points.double().numpy(), reference.double().numpy()).min(1)


@pytest.mark.parametrize(
    ("search", "chunk_size"),
    [(None, DEFAULT_CHUNK_SIZE), ("kdtree", 64), ("blocks", 256), ("blocks", 1000)],
)
def test_near_duplicates_get_their_exact_nearest_neighbour_in_float32(search, chunk_size):
    """The earlier search (a float32 ranking by ‖g‖² − 2⟨p, g⟩, re-checked inside the best block
    only) was off by up to 11× per point here and by 28–37 % in the Chamfer distance; the exact
    searches agree with float64 brute force to float32 rounding."""
    points, reference = _near_duplicates()
    options = {"chunk_size": chunk_size} | ({} if search is None else {"search": search})
    expected = _brute_force_nearest(points, reference)
    distance = nearest_neighbor_distance(points, reference, **options)
    assert distance.dtype == torch.float32
    np.testing.assert_allclose(distance.numpy(), expected, rtol=1e-6, atol=1e-12)
    backward = _brute_force_nearest(reference, points)
    chamfer = chamfer_distance([points], [reference], normalize=False, **options)
    expected_chamfer = (expected**2).mean() + (backward**2).mean()
    np.testing.assert_allclose(chamfer.item(), expected_chamfer, rtol=1e-5)


def test_kdtree_and_block_search_find_the_same_neighbours():
    points, reference = _clouds([333, 1025], 20)
    points = torch.cat([points, reference[:50]])  # some queries sit exactly on a reference point
    kdtree = nearest_neighbor_indices(points, reference, search="kdtree")
    blocks = nearest_neighbor_indices(points, reference, chunk_size=100, search="blocks")
    expected = cdist(points.numpy(), reference.numpy()).argmin(1)
    np.testing.assert_array_equal(kdtree.numpy(), expected)
    np.testing.assert_array_equal(blocks.numpy(), expected)
    assert kdtree.dtype == blocks.dtype == torch.long
    with pytest.raises(ValueError, match="search must be one of"):
        nearest_neighbor_indices(points, reference, search="dense")
    with pytest.raises(ValueError, match="chunk_size must be positive"):
        nearest_neighbor_distance(points, reference, chunk_size=0, search="kdtree")


def test_block_shape_is_bounded_by_the_cloud_sizes():
    assert block_shape(2910, 2910, chunk_size=10**6) == (2910, 2910)
    assert block_shape(5000, 30, chunk_size=1024) == (1024, 30)
    assert block_shape(1, 7, chunk_size=3) == (1, 3)


@pytest.mark.parametrize("search", SEARCHES)
def test_a_huge_chunk_size_on_small_clouds_allocates_no_more_than_the_clouds_need(search):
    """chunk_size=10**5 on 300 × 200 points: no operation may allocate more than one 300 × 200
    float64 block (480 kB; the earlier search allocated chunk_size × 200 and gathered chunk_size ×
    300 points, 440 MB)."""
    points, reference = (cloud.float() for cloud in _clouds([300, 200], 21))
    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as profiler:
        distance = nearest_neighbor_distance(points, reference, chunk_size=10**5, search=search)
    largest = max(event.cpu_memory_usage for event in profiler.events())
    assert largest <= 8 * 300 * 200
    np.testing.assert_allclose(distance.numpy(), _brute_force_nearest(points, reference), rtol=1e-6)
    # would be petabytes
    huge = nearest_neighbor_distance(points, reference, chunk_size=10**15, search=search)
    torch.testing.assert_close(huge, distance)


@pytest.mark.parametrize("squared", [True, False])
def test_chamfer_matches_brute_force_with_bbox_normalisation(squared):
    preds, target = _clouds([12, 30, 5], 3), _clouds([20, 9, 17], 4)
    target = [cloud * scale for cloud, scale in zip(target, (1.0, 3.0, 0.2), strict=True)]
    expected = [
        _brute_force_chamfer(p.numpy(), g.numpy(), squared, _diagonal(g))
        for p, g in zip(preds, target, strict=True)
    ]
    result = chamfer_distance(preds, target, squared=squared, reduction="none", chunk_size=4)
    np.testing.assert_allclose(result.numpy(), expected, rtol=1e-10)
    raw = chamfer_distance(preds, target, squared=squared, normalize=False, reduction="none")
    expected_raw = [
        _brute_force_chamfer(p.numpy(), g.numpy(), squared, 1.0)
        for p, g in zip(preds, target, strict=True)
    ]
    np.testing.assert_allclose(raw.numpy(), expected_raw, rtol=1e-10)


def test_scale_tensor_replaces_the_bbox_diagonal():
    preds, target = _clouds([15, 8], 5), _clouds([10, 11], 6)
    scale = torch.tensor([0.5, 4.0], dtype=torch.float64)
    expected = [
        _brute_force_chamfer(p.numpy(), g.numpy(), True, float(s))
        for p, g, s in zip(preds, target, scale, strict=True)
    ]
    np.testing.assert_allclose(
        chamfer_distance(preds, target, scale=scale, reduction="none").numpy(), expected
    )


def test_padded_batch_with_lengths_equals_list():
    preds, target = _clouds([12, 30, 5], 7), _clouds([20, 9, 17], 8)

    def pad(clouds):
        # far garbage in the padding
        padded = torch.full((len(clouds), 40, 3), 1e6, dtype=torch.float64)
        for i, cloud in enumerate(clouds):
            padded[i, : len(cloud)] = cloud
        return padded, torch.tensor([len(cloud) for cloud in clouds])

    (padded_preds, preds_lengths), (padded_target, target_lengths) = pad(preds), pad(target)
    from_padded = chamfer_distance(
        padded_preds,
        padded_target,
        preds_lengths=preds_lengths,
        target_lengths=target_lengths,
        reduction="none",
    )
    torch.testing.assert_close(from_padded, chamfer_distance(preds, target, reduction="none"))


def test_f_score_matches_kdtree_counts():
    preds, target = _clouds([200, 150], 9), _clouds([180, 220], 10)
    threshold = 0.05
    expected = []
    for p, g in zip(preds, target, strict=True):
        p, g = p.numpy() / _diagonal(g), g.numpy() / _diagonal(g)
        precision = np.mean(cKDTree(g).query(p)[0] <= threshold)
        recall = np.mean(cKDTree(p).query(g)[0] <= threshold)
        expected.append(2 * precision * recall / (precision + recall))
    np.testing.assert_allclose(
        f_score(preds, target, threshold, reduction="none").numpy(), expected
    )
    far = [target[0] + 10.0]
    assert f_score(far, target[:1], threshold, normalize=False).item() == 0.0


@pytest.mark.parametrize("reduction", ["mean", "median", "none"])
def test_metric_batches_equal_one_shot(reduction):
    preds, target = _clouds([12, 30, 5, 9, 20], 11), _clouds([20, 9, 17, 4, 6], 12)
    metric = ChamferDistance(f_score_threshold=0.1, reduction=reduction)
    metric.update(preds[:2], target[:2])
    metric.update(preds[2:], target[2:])
    result = metric.compute()
    torch.testing.assert_close(
        result["chamfer"], chamfer_distance(preds, target, reduction=reduction).float()
    )
    torch.testing.assert_close(
        result["f_score"], f_score(preds, target, 0.1, reduction=reduction).float()
    )
    plain = ChamferDistance(squared=False, reduction=reduction)
    plain.update(preds, target)
    expected = chamfer_distance(preds, target, squared=False, reduction=reduction).float()
    torch.testing.assert_close(plain.compute(), expected)


@pytest.mark.parametrize("search", SEARCHES)
def test_gradient_matches_dense_autograd(search):
    preds, target = _clouds([25], 13), _clouds([30], 14)
    p, g = preds[0].clone().requires_grad_(), target[0].clone().requires_grad_()
    chamfer_distance([p], [g], scale=torch.tensor([2.0]), chunk_size=8, search=search).backward()
    q, h = preds[0].clone().requires_grad_(), target[0].clone().requires_grad_()
    dense = torch.cdist(q / 2.0, h / 2.0) ** 2
    (dense.min(1).values.mean() + dense.min(0).values.mean()).backward()
    torch.testing.assert_close(p.grad, q.grad)
    torch.testing.assert_close(g.grad, h.grad)


def test_bad_input_is_named():
    good = _clouds([5], 15)
    with pytest.raises(ValueError, match=r"preds\[0\] is empty"):
        chamfer_distance([torch.zeros(0, 3)], good)
    with pytest.raises(ValueError, match=r"target\[1\] is empty"):
        chamfer_distance(
            torch.zeros(2, 4, 3), torch.ones(2, 4, 3), target_lengths=torch.tensor([4, 0])
        )
    nan = good[0].clone()
    nan[2, 0] = torch.nan
    with pytest.raises(ValueError, match=r"target\[0\] contains NaN or inf"):
        chamfer_distance(good, [nan])
    with pytest.raises(ValueError, match=r"preds\[0\] must be \(N, 3\)"):
        chamfer_distance([torch.zeros(4, 2)], good)
    with pytest.raises(ValueError, match="preds_lengths is only for padded tensors"):
        chamfer_distance(good, good, preds_lengths=torch.tensor([5]))
    with pytest.raises(ValueError, match="preds has 1 clouds and target 2"):
        chamfer_distance(good, good * 2)
    with pytest.raises(ValueError, match=r"target\[0\] has a zero bounding-box diagonal"):
        chamfer_distance(good, [torch.zeros(3, 3)])
    with pytest.raises(ValueError, match="scale was given with normalize=False"):
        chamfer_distance(good, good, scale=torch.ones(1), normalize=False)


@pytest.mark.slow
def test_100k_by_100k_points_stay_within_a_small_memory_bound():
    """Dense distances would need 40 GB (float32); the CPU default (k-d tree, O(N + M)) must stay
    well under 1 GB. The block search's bound is checked on small clouds (allocation per operation)
    above."""
    script = textwrap.dedent(
        """
        import resource, time, torch
        from metrics.functional import chamfer_distance
        generator = torch.Generator().manual_seed(0)
        preds = torch.rand(1, 100_000, 3, generator=generator)
        target = torch.rand(1, 100_000, 3, generator=generator)
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        start = time.perf_counter()
        value = chamfer_distance(preds, target)
        seconds = time.perf_counter() - start
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
        print(f"{value.item():.4e} {seconds:.1f} {peak / 1024:.0f}")
        """
    )
    output = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True
    ).stdout
    _, _, extra_mib = output.split()
    assert float(extra_mib) < 1024
