import inspect
from dataclasses import replace

import pytest
import torch
from torch import nn

from geometry.rotations import random_rotations
from networks.baseline_ma import PAPER_BASELINE_MA, TINY_BASELINE_MA, BaselineMA, BaselineMAConfig
from networks.estimate import Estimate, apply_update
from networks.resnet import ResNet18
from networks.transposer import TransPoser

SMALL = BaselineMAConfig(latent_dim=8, backbone_width=4, head_hidden=16)
SIZE = 32


def count(module):
    return sum(p.numel() for p in module.parameters())


def make_inputs(batch, views, channels=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return tuple(torch.randn(batch, views, channels, SIZE, SIZE, generator=g) for _ in range(3))


def make_estimate(batch, latent_dim=SMALL.latent_dim, seed=0):
    g = torch.Generator().manual_seed(seed)
    return Estimate.from_pose(
        random_rotations(batch, generator=g),
        0.7 + 0.6 * torch.rand(batch, 3, generator=g),
        torch.rand(batch, 3, generator=g) - 0.5,
        torch.randn(batch, latent_dim, generator=g),
    )


def model_of(config=SMALL):
    torch.manual_seed(0)
    return BaselineMA(config)


def test_structure_is_backbone_plus_heads_only():
    model = BaselineMA(PAPER_BASELINE_MA)
    assert count(model.features.backbone) == count(ResNet18(4, 64))
    feature = 3 * 512
    linear = lambda i, o: i * o + o  # noqa: E731
    heads = sum(linear(feature + n, 256) + linear(256, n) for n in (3, 3, 3, 3, 256))
    assert count(model.update_heads) == heads
    assert count(model) == count(ResNet18(4, 64)) + heads
    assert not any(isinstance(m, (nn.MultiheadAttention, nn.LayerNorm)) for m in model.modules())
    assert not any(
        word in name
        for name, _ in model.named_parameters()
        for word in ("encoder", "decoder", "camera_pe", "current_view")
    )
    assert BaselineMA(replace(SMALL, use_nocs=False)).features.backbone.conv1.weight.shape[1] == 2
    assert TINY_BASELINE_MA.latent_dim == 64


def test_same_forward_signature_as_transposer():
    baseline, transposer = (
        inspect.signature(m.forward).parameters.keys() for m in (BaselineMA, TransPoser)
    )
    assert baseline == transposer


def test_update_is_the_mean_of_single_view_updates():
    """The reference: each view run on its own as a one-view input, then averaged by hand."""
    model = model_of().eval()
    observed, predicted, difference = make_inputs(2, 4)
    mask = torch.tensor([[True, True, True, False], [True, True, True, True]])
    observed[0, 3] = float("nan")  # a padded view is never read
    estimate = make_estimate(2)
    with torch.no_grad():
        update, tokens, attention = model(observed, predicted, difference, None, mask, estimate)
        for sample in range(2):
            one = Estimate(*(t[sample : sample + 1] for t in estimate.as_tuple()))
            singles = [
                model(
                    observed[sample : sample + 1, [k]],
                    predicted[sample : sample + 1, [k]],
                    difference[sample : sample + 1, [k]],
                    None,
                    torch.ones(1, 1, dtype=torch.bool),
                    one,
                )
                for k in range(int(mask[sample].sum()))
            ]
            for field, value in enumerate(update.as_tuple()):
                expected = torch.stack([s.update.as_tuple()[field][0] for s in singles]).mean(0)
                torch.testing.assert_close(value[sample], expected, atol=1e-5, rtol=1e-5)
    assert tokens is None and attention is None
    assert (update.s > 0).all()


def test_order_and_previous_tokens_do_not_matter():
    model = model_of().eval()
    inputs = make_inputs(1, 3)
    mask = torch.ones(1, 3, dtype=torch.bool)
    order = torch.tensor([2, 0, 1])
    with torch.no_grad():
        update = model(*inputs, None, mask, make_estimate(1)).update
        permuted = model(
            *(x[:, order] for x in inputs),
            torch.randn(1, 3, 7),
            mask,
            make_estimate(1),
            torch.randn(1, 2, 9),
            torch.ones(1, 2, dtype=torch.bool),
        ).update
    for a, b in zip(update.as_tuple(), permuted.as_tuple(), strict=True):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


def test_forward_backward_and_apply_update():
    model = BaselineMA(TINY_BASELINE_MA)
    inputs = make_inputs(2, 3)
    estimate = make_estimate(2, TINY_BASELINE_MA.latent_dim)
    update, _, _ = model(*inputs, None, torch.ones(2, 3, dtype=torch.bool), estimate)
    assert [t.shape for t in update.as_tuple()] == [(2, 3)] * 4 + [(2, 64)]
    new = apply_update(estimate, update)
    sum(x.square().mean() for x in new.as_tuple()).backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in model.parameters())


def test_bad_input_gets_a_clear_error():
    model = model_of().eval()
    inputs = make_inputs(1, 2)
    with pytest.raises(ValueError, match="at least one valid view"):
        model(*inputs, None, torch.zeros(1, 2, dtype=torch.bool), make_estimate(1))
    with pytest.raises(ValueError, match=r"\(B, K, 2, H, W\)"):
        model_of(replace(SMALL, use_nocs=False))(
            *inputs, None, torch.ones(1, 2, dtype=torch.bool), make_estimate(1)
        )
    with pytest.raises(ValueError, match="latent_dim"):
        model(*inputs, None, torch.ones(1, 2, dtype=torch.bool), make_estimate(1, latent_dim=3))
