"""AlignmentAccuracy / alignment_accuracy / scan2cad_rotation_error against loops over numpy and
scipy."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from metrics import AlignmentAccuracy
from metrics.functional import (
    SCAN2CAD_CLASS_NAMES,
    alignment_accuracy,
    alignment_errors,
    scan2cad_rotation_error,
)

LABELS = ["__SYM_NONE", "__SYM_ROTATE_UP_2", "__SYM_ROTATE_UP_4", "__SYM_ROTATE_UP_INF"]
CATIDS = [
    "03001627",
    "04379243",
    "02747177",
    "03337140",
    "03928116",
    "02933112",
]  # last three: other, cabinet


def _about_up(degrees: float) -> Rotation:
    return Rotation.from_rotvec([0.0, math.radians(degrees), 0.0])


def _poses(n: int, seed: int) -> tuple[dict, dict, list[str], list[str]]:
    """Predictions near their ground truth, so that about half fit; rotations off about the up axis
    too."""
    rng = np.random.default_rng(seed)
    gt_rotation = Rotation.random(n, random_state=seed)
    tilt = Rotation.from_rotvec(rng.normal(scale=0.2, size=(n, 3)))
    spin = Rotation.from_rotvec(
        np.outer(rng.choice([0.0, 90.0, 180.0, 270.0], n) * math.pi / 180, [0, 1, 0])
    )
    target = {
        "translation": torch.from_numpy(rng.normal(size=(n, 3))),
        "rotation": torch.from_numpy(gt_rotation.as_matrix()),
        "scale": torch.from_numpy(rng.uniform(0.5, 2.0, size=(n, 3))),
    }
    preds = {
        "translation": target["translation"]
        + torch.from_numpy(rng.normal(scale=0.12, size=(n, 3))),
        "rotation": torch.from_numpy((gt_rotation * spin * tilt).as_matrix()),
        "scale": target["scale"] * torch.from_numpy(rng.uniform(0.75, 1.25, size=(n, 3))),
    }
    return preds, target, list(rng.choice(CATIDS, n)), list(rng.choice(LABELS, n))


def _reference_angle(pred_matrix: torch.Tensor, gt_matrix: torch.Tensor, label: str) -> float:
    """Degrees, by scipy: min over the discrete symmetry; for INF numpy's angle between the up axes
    (that this equals the minimum over all turns about up is checked in test_rotation.py)."""
    pred, gt = Rotation.from_matrix(pred_matrix.numpy()), Rotation.from_matrix(gt_matrix.numpy())
    if label == "__SYM_ROTATE_UP_INF":
        return math.degrees(
            np.arccos(np.clip(pred.as_matrix()[:, 1] @ gt.as_matrix()[:, 1], -1, 1))
        )
    steps = {"__SYM_NONE": 1, "__SYM_ROTATE_UP_2": 2, "__SYM_ROTATE_UP_4": 4}[label]
    return math.degrees(
        min((pred.inv() * gt * _about_up(360.0 * k / steps)).magnitude() for k in range(steps))
    )


def _reference_fits(preds: dict, target: dict, labels: list[str]) -> list[bool]:
    """Scan2CAD's rule, one sample at a time."""
    fits = []
    for i, label in enumerate(labels):
        t = np.linalg.norm(preds["translation"][i].numpy() - target["translation"][i].numpy())
        r = _reference_angle(preds["rotation"][i], target["rotation"][i], label)
        s = 100 * abs(np.mean(preds["scale"][i].numpy() / target["scale"][i].numpy()) - 1)
        fits.append(bool(t <= 0.2 and r <= 20 and s <= 20))
    return fits


def _reference_accuracy(
    fits: list[bool], catids: list[str]
) -> tuple[float, float, dict[str, float]]:
    names = {
        "03001627": "chair",
        "04379243": "table",
        "02747177": "trashbin",
        "02933112": "cabinet",
    }
    good, total = {}, {}
    for fit, catid in zip(fits, catids, strict=True):
        name = names.get(catid, "other")
        total[name] = total.get(name, 0) + 1
        good[name] = good.get(name, 0) + int(fit)
    per_class = {name: good[name] / total[name] for name in total}
    return float(np.mean(list(per_class.values()))), sum(good.values()) / len(fits), per_class


def test_errors_match_scipy():
    preds, target, _, labels = _poses(40, 0)
    t, r, s = alignment_errors(preds, target, labels)
    difference = (preds["translation"] - target["translation"]).numpy()
    np.testing.assert_allclose(t.numpy(), np.linalg.norm(difference, axis=1))
    expected = [
        _reference_angle(preds["rotation"][i], target["rotation"][i], label)
        for i, label in enumerate(labels)
    ]
    np.testing.assert_allclose(r.numpy(), expected, atol=1e-6)
    ratio = (preds["scale"] / target["scale"]).numpy()
    np.testing.assert_allclose(s.numpy(), 100 * np.abs(ratio.mean(1) - 1))


def test_accuracy_matches_a_loop_over_samples():
    preds, target, catids, labels = _poses(200, 1)
    fits = _reference_fits(preds, target, labels)
    assert 0.2 < np.mean(fits) < 0.8  # the data exercise both outcomes
    class_average, instance_average, per_class = _reference_accuracy(fits, catids)
    result = alignment_accuracy(preds, target, catids, labels)
    assert result["class_average"].item() == pytest.approx(class_average)
    assert result["instance_average"].item() == pytest.approx(instance_average)
    for name, value in zip(SCAN2CAD_CLASS_NAMES, result["per_class"].tolist(), strict=True):
        if name in per_class:
            assert value == pytest.approx(per_class[name])
        else:
            assert math.isnan(value)  # no ground truth: NaN and out of the class average
    indices = torch.tensor([SCAN2CAD_CLASS_NAMES.index(name) for name in ("chair", "table")])
    by_index = alignment_accuracy(preds, target, indices.repeat(100), labels)
    by_catid = alignment_accuracy(preds, target, ["03001627", "04379243"] * 100, labels)
    torch.testing.assert_close(by_index, by_catid, equal_nan=True)


def test_thresholds_are_inclusive():
    one = torch.ones(2, 3, dtype=torch.float64)
    target = {
        "translation": 0 * one,
        "rotation": torch.eye(3, dtype=torch.float64).expand(2, 3, 3),
        "scale": one,
    }
    preds = {
        "translation": torch.tensor([[0.2, 0.0, 0.0], [0.0, 0.0, 0.0]], dtype=torch.float64),
        "rotation": torch.from_numpy(
            np.stack([_about_up(20.0).as_matrix(), _about_up(20.001).as_matrix()])
        ),
        "scale": torch.tensor([[1.2, 1.2, 1.2], [1.0, 1.0, 1.0]], dtype=torch.float64),
    }
    result = alignment_accuracy(preds, target, ["03001627", "03001627"])
    # the first sits on all three thresholds; the second 0.001° over
    assert result["instance_average"].item() == 0.5


@pytest.mark.parametrize("two_axis", [False, True])
def test_metric_batches_equal_one_shot(two_axis):
    preds, target, catids, labels = _poses(30, 2)
    metric = AlignmentAccuracy()
    for start, stop in ((0, 7), (7, 20), (20, 30)):
        part = {key: value[start:stop] for key, value in preds.items()}
        if two_axis:
            part["rotation"] = (part["rotation"][..., :, 1], part["rotation"][..., :, 0])
        gt = {key: value[start:stop] for key, value in target.items()}
        metric.update(part, gt, catids[start:stop], labels[start:stop])
    expected = alignment_accuracy(preds, target, catids, labels)
    torch.testing.assert_close(metric.compute(), expected, equal_nan=True)


def test_benchmark_rotation_error_matches_a_scipy_loop_with_its_quirks():
    rng = np.random.default_rng(3)
    gt = Rotation.random(60, random_state=4)
    pred = gt * Rotation.from_rotvec(rng.normal(scale=0.6, size=(60, 3)))
    # unnormalised, as a prediction file may hold them
    norms = rng.choice([1.0, 0.9, 1.1, 2.0], size=60)
    quaternions = pred.as_quat(scalar_first=True) * norms[:, None]
    labels = list(rng.choice(LABELS, 60))
    expected = []
    for i, label in enumerate(labels):
        steps = {
            "__SYM_NONE": 1,
            "__SYM_ROTATE_UP_2": 2,
            "__SYM_ROTATE_UP_4": 4,
            "__SYM_ROTATE_UP_INF": 36,
        }[label]
        errors = []
        for k in range(steps):
            dot = abs(
                quaternions[i] @ (gt[i] * _about_up(360.0 * k / steps)).as_quat(scalar_first=True)
            )
            # acos domain error → 0
            errors.append(0.0 if dot > 1 else math.degrees(2 * math.acos(dot)))
        expected.append(min(errors))
    target = torch.from_numpy(gt.as_quat(scalar_first=True))
    result = scan2cad_rotation_error(torch.from_numpy(quaternions), target, labels)
    np.testing.assert_allclose(result.numpy(), expected, atol=1e-6)
    assert any(e == 0.0 for e in expected) and any(e > 20 for e in expected)
    # INF is sampled every 10°, as the benchmark does: a 5° turn about up costs 5°
    turned = torch.from_numpy(_about_up(5.0).as_quat(scalar_first=True))[None]
    five = scan2cad_rotation_error(
        turned, torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64), "__SYM_ROTATE_UP_INF"
    )
    assert five.item() == pytest.approx(5.0)


def test_bad_input_is_named():
    preds, target, catids, labels = _poses(3, 5)
    with pytest.raises(ValueError, match="preds pose has no 'scale'"):
        alignment_accuracy(
            {"translation": preds["translation"], "rotation": preds["rotation"]}, target, catids
        )
    with pytest.raises(ValueError, match="class indices must be in"):
        alignment_accuracy(preds, target, torch.tensor([0, 1, 9]))
    with pytest.raises(ValueError, match="expected 3 classes"):
        alignment_accuracy(preds, target, catids[:2])
    preds["translation"][1, 0] = torch.nan
    with pytest.raises(
        ValueError, match=r"preds translation contains NaN or inf \(batch indices \[1\]\)"
    ):
        AlignmentAccuracy().update(preds, target, catids, labels)
