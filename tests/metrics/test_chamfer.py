"""ChamferDistance / chamfer_distance / f_score against brute-force numpy and scipy's cKDTree."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from metrics import ChamferDistance
from metrics.functional import chamfer_distance, f_score, nearest_neighbor_distance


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


@pytest.mark.parametrize("chunk_size", [1, 7, 1024])
def test_nearest_neighbour_matches_kdtree(chunk_size):
    points, reference = _clouds([100, 53], 1)
    expected, _ = cKDTree(reference.numpy()).query(points.numpy())
    distance = nearest_neighbor_distance(points, reference, chunk_size=chunk_size)
    np.testing.assert_allclose(distance.numpy(), expected, rtol=1e-12)


def test_nearest_neighbour_is_accurate_far_from_the_origin_in_float32():
    """The ranking ‖g‖² − 2⟨p, g⟩ is done on centred clouds and the distance recomputed exactly."""
    points, reference = (cloud.float() * 0.05 + 300.0 for cloud in _clouds([500, 400], 2))  # 5 cm, 300 m away
    expected, _ = cKDTree(reference.double().numpy()).query(points.double().numpy())
    np.testing.assert_allclose(nearest_neighbor_distance(points, reference).numpy(), expected, rtol=1e-5)


@pytest.mark.parametrize("squared", [True, False])
def test_chamfer_matches_brute_force_with_bbox_normalisation(squared):
    preds, target = _clouds([12, 30, 5], 3), _clouds([20, 9, 17], 4)
    target = [cloud * scale for cloud, scale in zip(target, (1.0, 3.0, 0.2), strict=True)]
    expected = [
        _brute_force_chamfer(p.numpy(), g.numpy(), squared, _diagonal(g)) for p, g in zip(preds, target, strict=True)
    ]
    result = chamfer_distance(preds, target, squared=squared, reduction="none", chunk_size=4)
    np.testing.assert_allclose(result.numpy(), expected, rtol=1e-10)
    raw = chamfer_distance(preds, target, squared=squared, normalize=False, reduction="none")
    expected_raw = [
        _brute_force_chamfer(p.numpy(), g.numpy(), squared, 1.0) for p, g in zip(preds, target, strict=True)
    ]
    np.testing.assert_allclose(raw.numpy(), expected_raw, rtol=1e-10)


def test_scale_tensor_replaces_the_bbox_diagonal():
    preds, target = _clouds([15, 8], 5), _clouds([10, 11], 6)
    scale = torch.tensor([0.5, 4.0], dtype=torch.float64)
    expected = [
        _brute_force_chamfer(p.numpy(), g.numpy(), True, float(s)) for p, g, s in zip(preds, target, scale, strict=True)
    ]
    np.testing.assert_allclose(chamfer_distance(preds, target, scale=scale, reduction="none").numpy(), expected)


def test_padded_batch_with_lengths_equals_list():
    preds, target = _clouds([12, 30, 5], 7), _clouds([20, 9, 17], 8)

    def pad(clouds):
        padded = torch.full((len(clouds), 40, 3), 1e6, dtype=torch.float64)  # far garbage in the padding
        for i, cloud in enumerate(clouds):
            padded[i, : len(cloud)] = cloud
        return padded, torch.tensor([len(cloud) for cloud in clouds])

    (padded_preds, preds_lengths), (padded_target, target_lengths) = pad(preds), pad(target)
    from_padded = chamfer_distance(
        padded_preds, padded_target, preds_lengths=preds_lengths, target_lengths=target_lengths, reduction="none"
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
    np.testing.assert_allclose(f_score(preds, target, threshold, reduction="none").numpy(), expected)
    far = [target[0] + 10.0]
    assert f_score(far, target[:1], threshold, normalize=False).item() == 0.0


@pytest.mark.parametrize("reduction", ["mean", "median", "none"])
def test_metric_batches_equal_one_shot(reduction):
    preds, target = _clouds([12, 30, 5, 9, 20], 11), _clouds([20, 9, 17, 4, 6], 12)
    metric = ChamferDistance(f_score_threshold=0.1, reduction=reduction)
    metric.update(preds[:2], target[:2])
    metric.update(preds[2:], target[2:])
    result = metric.compute()
    torch.testing.assert_close(result["chamfer"], chamfer_distance(preds, target, reduction=reduction).float())
    torch.testing.assert_close(result["f_score"], f_score(preds, target, 0.1, reduction=reduction).float())
    plain = ChamferDistance(squared=False, reduction=reduction)
    plain.update(preds, target)
    expected = chamfer_distance(preds, target, squared=False, reduction=reduction).float()
    torch.testing.assert_close(plain.compute(), expected)


def test_gradient_matches_dense_autograd():
    preds, target = _clouds([25], 13), _clouds([30], 14)
    p = preds[0].clone().requires_grad_()
    chamfer_distance([p], target, chunk_size=8).backward()
    q = preds[0].clone().requires_grad_()
    dense = torch.cdist(q / _diagonal(target[0]), target[0] / _diagonal(target[0])) ** 2
    (dense.min(1).values.mean() + dense.min(0).values.mean()).backward()
    torch.testing.assert_close(p.grad, q.grad)


def test_bad_input_is_named():
    good = _clouds([5], 15)
    with pytest.raises(ValueError, match=r"preds\[0\] is empty"):
        chamfer_distance([torch.zeros(0, 3)], good)
    with pytest.raises(ValueError, match=r"target\[1\] is empty"):
        chamfer_distance(torch.zeros(2, 4, 3), torch.ones(2, 4, 3), target_lengths=torch.tensor([4, 0]))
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
    """Dense distances would need 40 GB (float32); the blockwise search must stay well under 1 GB."""
    script = textwrap.dedent(
        """
        import resource, time, torch
        from metrics.functional import chamfer_distance
        generator = torch.Generator().manual_seed(0)
        preds, target = torch.rand(1, 100_000, 3, generator=generator), torch.rand(1, 100_000, 3, generator=generator)
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        start = time.perf_counter()
        value = chamfer_distance(preds, target)
        seconds = time.perf_counter() - start
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
        print(f"{value.item():.4e} {seconds:.1f} {peak / 1024:.0f}")
        """
    )
    output = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    _, _, extra_mib = output.split()
    assert float(extra_mib) < 1024
