"""What Lightning relies on: ``forward`` gives the batch value and accumulates, ``reset`` clears."""

import pytest
import torch
from scipy.spatial.transform import Rotation

from metrics import AlignmentAccuracy, ChamferDistance, RotationError, ScaleError, TranslationError


def _batches():
    generator = torch.Generator().manual_seed(0)
    rotations = torch.from_numpy(Rotation.random(12, random_state=0).as_matrix()).float()
    translation = torch.randn(12, 3, generator=generator) * 0.2
    scale = 0.8 + 0.4 * torch.rand(12, 3, generator=generator)
    pose = {"translation": translation[:6], "rotation": rotations[:6], "scale": scale[:6]}
    target = {"translation": translation[6:], "rotation": rotations[6:], "scale": scale[6:]}
    clouds = [torch.rand(10 + i, 3, generator=generator) for i in range(12)]
    catids = ["03001627", "04379243", "03001627", "03337140", "02747177", "03001627"]
    return {
        RotationError: (rotations[:6], rotations[6:]),
        TranslationError: (translation[:6], translation[6:]),
        ScaleError: (scale[:6], scale[6:]),
        ChamferDistance: (clouds[:6], clouds[6:]),
        AlignmentAccuracy: (pose, target, catids),
    }


def _split(args, part: slice):
    def cut(value):
        if isinstance(value, dict):
            return {key: cut(item) for key, item in value.items()}
        return value[part]

    return tuple(cut(value) for value in args)


CLASSES = [RotationError, TranslationError, ScaleError, ChamferDistance, AlignmentAccuracy]


@pytest.mark.parametrize("metric_class", CLASSES)
def test_forward_reset_and_flags(metric_class):
    args = _batches()[metric_class]
    assert metric_class.full_state_update is False
    assert metric_class.higher_is_better is (metric_class is AlignmentAccuracy)
    metric, reference = metric_class(), metric_class()
    first, second = _split(args, slice(0, 2)), _split(args, slice(2, 6))
    reference.update(*first)
    torch.testing.assert_close(metric(*first), reference.compute(), equal_nan=True)
    metric(*second)
    everything = metric_class()
    everything.update(*args)
    torch.testing.assert_close(metric.compute(), everything.compute(), equal_nan=True)
    metric.reset()
    metric.update(*second)
    reference.reset()
    reference.update(*second)
    torch.testing.assert_close(metric.compute(), reference.compute(), equal_nan=True)
