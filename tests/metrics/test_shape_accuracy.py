"""The stand-in shape accuracy against a naive numpy loop and hand cases, and the Metric's protocol
(its DDP sync: tests/metrics/test_ddp.py)."""

import math
from collections import defaultdict

import numpy as np
import pytest
import torch

from metrics.functional.alignment import SCAN2CAD_CLASS_NAMES
from metrics.functional.shape_accuracy import ShapeThresholds, shape_accuracy, shape_errors
from metrics.shape_accuracy import ShapeAccuracy

CATIDS = ["03001627", "04379243", "03001627", "03337140", "02933112", "03001627", "04379243"]
NAMES = {"03001627": "chair", "04379243": "table", "02933112": "cabinet", "03337140": "other"}


def _clouds(seed: int = 0) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Ground-truth clouds in a 1 m box and predictions displaced by 0 … 8 cm noise, so that some
    are accurate."""
    generator = torch.Generator().manual_seed(seed)
    target, preds = [], []
    for i in range(len(CATIDS)):
        cloud = torch.rand(30 + 7 * i, 3, generator=generator, dtype=torch.float64)
        target.append(cloud)
        noise = 0.012 * i * torch.randn(25 + 5 * i, 3, generator=generator, dtype=torch.float64)
        preds.append(cloud[torch.randint(len(cloud), (25 + 5 * i,), generator=generator)] + noise)
    return preds, target


def _naive(preds, target, tau: float, minimum: float):
    """Per object (chamfer, f_score) by a double loop over points, and {class: (accurate,
    total)}."""
    errors, counts = [], defaultdict(lambda: [0, 0])
    for p, g, catid in zip(preds, target, CATIDS, strict=True):
        p, g = p.numpy(), g.numpy()
        d = np.array([[math.sqrt(((a - b) ** 2).sum()) for b in g] for a in p])
        forward, backward = d.min(1), d.min(0)
        precision, recall = (forward <= tau).mean(), (backward <= tau).mean()
        f = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
        errors.append((forward.mean() + backward.mean(), f))
        counts[NAMES[catid]][1] += 1
        counts[NAMES[catid]][0] += int(f >= minimum)
    return np.array(errors), dict(counts)


@pytest.mark.parametrize("tau, minimum", [(0.05, 0.5), (0.03, 0.8)])
def test_functional_and_metric_match_a_naive_loop(tau, minimum):
    preds, target = _clouds()
    expected, counts = _naive(preds, target, tau, minimum)
    chamfer, f_score = shape_errors(preds, target, tau)
    np.testing.assert_allclose(chamfer.numpy(), expected[:, 0], rtol=1e-12)
    np.testing.assert_allclose(f_score.numpy(), expected[:, 1], rtol=1e-12)
    accurate = {name: good for name, (good, _) in counts.items()}
    assert 0 < sum(accurate.values()) < len(CATIDS)  # the data exercise both outcomes
    per_class = {name: good / total for name, (good, total) in counts.items()}
    result = shape_accuracy(preds, target, CATIDS, ShapeThresholds(tau, minimum))
    metric = ShapeAccuracy(ShapeThresholds(tau, minimum))
    metric.update(preds[:3], target[:3], CATIDS[:3])
    metric.update(preds[3:], target[3:], CATIDS[3:])
    computed = metric.compute()
    for values in (result, computed):
        got = dict(zip(SCAN2CAD_CLASS_NAMES, values["per_class"].tolist(), strict=True))
        assert {name: got[name] for name in per_class} == pytest.approx(per_class, rel=1e-12)
        assert all(math.isnan(got[name]) for name in SCAN2CAD_CLASS_NAMES if name not in per_class)
        assert float(values["class_average"]) == pytest.approx(
            np.mean(list(per_class.values())), rel=1e-12
        )
        assert float(values["instance_average"]) == pytest.approx(
            sum(accurate.values()) / len(CATIDS), rel=1e-12
        )
    chair = [i for i, catid in enumerate(CATIDS) if catid == "03001627"]
    index = SCAN2CAD_CLASS_NAMES.index("chair")
    assert float(computed["chamfer"][index]) == pytest.approx(expected[chair, 0].mean(), rel=1e-12)
    assert float(computed["f_score"][index]) == pytest.approx(expected[chair, 1].mean(), rel=1e-12)
    assert math.isnan(float(computed["chamfer"][SCAN2CAD_CLASS_NAMES.index("sofa")]))


def _grid(spacing: float = 0.5) -> torch.Tensor:
    axis = torch.arange(3, dtype=torch.float64) * spacing
    return torch.cartesian_prod(axis, axis, axis)


def test_identical_clouds_are_perfect():
    cloud = _grid()
    chamfer, f_score = shape_errors([cloud], [cloud.clone()])
    assert chamfer.tolist() == [0.0] and f_score.tolist() == [1.0]
    assert float(shape_accuracy([cloud], [cloud], ["03001627"])["instance_average"]) == 1.0


@pytest.mark.parametrize(
    "shift, tau, f", [(0.03, 0.05, 1.0), (0.0625, 0.0625, 1.0), (0.1, 0.05, 0.0)]
)
def test_a_shifted_cloud_has_twice_the_shift_as_chamfer_distance(shift, tau, f):
    # points 0.5 m apart: the nearest neighbour of a shifted point is its own original
    cloud = _grid()
    moved = cloud + torch.tensor([0.0, 0.0, shift], dtype=torch.float64)
    chamfer, f_score = shape_errors([moved], [cloud], tau)
    assert float(chamfer[0]) == pytest.approx(2 * shift, rel=1e-12)
    assert float(f_score[0]) == f  # 0.0625 = 2⁻⁴ is exact in binary: τ is inclusive
    result = shape_accuracy([moved], [cloud], ["04379243"], ShapeThresholds(distance=tau))
    assert float(result["instance_average"]) == f


def test_extra_far_points_lower_precision_only():
    cloud = _grid()
    extra = torch.cat([cloud, cloud + 10.0])  # precision 1/2, recall 1: F = 2/3
    _, f_score = shape_errors([extra], [cloud])
    assert float(f_score[0]) == pytest.approx(2 / 3, rel=1e-12)
    assert float(shape_accuracy([extra], [cloud], ["03001627"])["instance_average"]) == 1.0
    strict = ShapeThresholds(f_score=0.7)
    assert float(shape_accuracy([extra], [cloud], ["03001627"], strict)["instance_average"]) == 0.0


def test_an_f_score_of_exactly_one_half_is_accurate():
    cloud = _grid()
    # precision = recall = 1/2
    preds, target = (
        torch.cat([cloud, cloud + 10.0]),
        torch.cat([cloud, cloud - 10.0]),
    )
    _, f_score = shape_errors([preds], [target])
    assert f_score.tolist() == [0.5]
    assert float(shape_accuracy([preds], [target], ["03001627"])["instance_average"]) == 1.0


def test_padded_clouds_and_class_indices_give_the_same_result():
    preds, target = _clouds(3)
    width = max(len(c) for c in preds + target)

    def pad(clouds):
        return torch.stack(
            [torch.cat([c, torch.full((width - len(c), 3), 99.0, dtype=c.dtype)]) for c in clouds]
        )

    def lengths(clouds):
        return torch.tensor([len(c) for c in clouds])

    indices = torch.tensor([SCAN2CAD_CLASS_NAMES.index(NAMES[c]) for c in CATIDS])
    listed = shape_accuracy(preds, target, CATIDS)
    padded = shape_accuracy(
        pad(preds),
        pad(target),
        indices,
        preds_lengths=lengths(preds),
        target_lengths=lengths(target),
    )
    torch.testing.assert_close(padded, listed, equal_nan=True)


@pytest.mark.parametrize("distance, f", [(0.0, 0.5), (-0.1, 0.5), (0.05, 1.5)])
def test_bad_thresholds_are_refused(distance, f):
    with pytest.raises(ValueError, match="distance > 0"):
        ShapeThresholds(distance, f)


def test_forward_reset_and_flags():
    preds, target = _clouds(1)
    assert ShapeAccuracy.full_state_update is False and ShapeAccuracy.higher_is_better is True
    metric, first, everything = ShapeAccuracy(), ShapeAccuracy(), ShapeAccuracy()
    first.update(preds[:2], target[:2], CATIDS[:2])
    torch.testing.assert_close(
        metric(preds[:2], target[:2], CATIDS[:2]), first.compute(), equal_nan=True
    )
    metric(preds[2:], target[2:], CATIDS[2:])
    everything.update(preds, target, CATIDS)
    torch.testing.assert_close(metric.compute(), everything.compute(), equal_nan=True)
    metric.reset()
    metric.update(preds[:2], target[:2], CATIDS[:2])
    torch.testing.assert_close(metric.compute(), first.compute(), equal_nan=True)
