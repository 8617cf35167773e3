import math

import pytest
import torch
from torch import nn

from networks.resnet import ResNet18


def conv(c_in, c_out, k):
    return c_in * c_out * k * k  # no bias: every ResNet convolution is followed by BatchNorm


def bn(c):
    return 2 * c  # weight and bias (running statistics are buffers)


def resnet18_parameter_count(in_channels, width):
    """He et al. 2016, Table 1 ("18-layer"), counted from the layer shapes, without the fc layer."""
    total = conv(in_channels, width, 7) + bn(width)
    c_in = width
    for stage in range(4):
        c_out = width * 2**stage
        first = conv(c_in, c_out, 3) + bn(c_out) + conv(c_out, c_out, 3) + bn(c_out)
        if stage > 0:  # stride 2 and more channels: 1x1 projection shortcut
            first += conv(c_in, c_out, 1) + bn(c_out)
        second = 2 * (conv(c_out, c_out, 3) + bn(c_out))
        total += first + second
        c_in = c_out
    return total


def count(module):
    return sum(p.numel() for p in module.parameters())


@pytest.fixture(scope="module")
def paper_backbone():
    torch.manual_seed(0)
    return ResNet18(in_channels=4, width=64)


def test_reference_count_is_torchvisions_resnet18():
    # torchvision's resnet18 has 11,689,512 parameters; its fc layer 512 * 1000 + 1000
    assert resnet18_parameter_count(3, 64) == 11_689_512 - (512 * 1000 + 1000) == 11_176_512


def test_parameter_count_matches_resnet18(paper_backbone):
    assert count(ResNet18(in_channels=3, width=64)) == 11_176_512
    assert count(paper_backbone) == resnet18_parameter_count(4, 64) == 11_176_512 + 64 * 7 * 7
    assert count(ResNet18(in_channels=2, width=16)) == resnet18_parameter_count(2, 16)
    assert paper_backbone.conv1.weight.shape == (64, 4, 7, 7)
    convs = [m for m in paper_backbone.modules() if isinstance(m, nn.Conv2d)]
    # 16 block convolutions + the stem: 17 + fc = 18
    assert sum(m.kernel_size == (3, 3) for m in convs) + 1 == 17
    assert not any(isinstance(m, nn.Linear) for m in paper_backbone.modules())


def test_output_shapes_for_128_pixel_images(paper_backbone):
    paper_backbone.eval()
    images = torch.randn(1, 4, 128, 128)
    with torch.no_grad():
        assert paper_backbone.feature_map(images).shape == (1, 512, 4, 4)  # 128 / 32
        features = paper_backbone(images)  # batch 1 in eval mode
    assert features.shape == (1, 512) and paper_backbone.feature_dim == 512
    assert torch.isfinite(features).all()
    tiny = ResNet18(in_channels=4, width=16).train()
    out = tiny(torch.randn(2, 4, 128, 128))
    assert out.shape == (2, 128) and tiny.feature_dim == 128
    # odd sizes round up through the five stride-2 stages: 100 -> 50 -> 25 -> 25 -> 13 -> 7 -> 4
    assert tiny.feature_map(torch.randn(2, 4, 100, 100)).shape == (2, 128, 4, 4)


def test_global_average_pooling_of_the_last_stage():
    torch.manual_seed(1)
    model = ResNet18(in_channels=4, width=8).eval()
    images = torch.randn(3, 4, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(model(images), model.feature_map(images).mean(dim=(2, 3)))


def test_kaiming_initialisation(paper_backbone):
    weight = paper_backbone.layer4[1].conv2.weight  # 512 x 512 x 3 x 3: fan_out = 512 * 9
    assert weight.std().item() == pytest.approx(math.sqrt(2.0 / (512 * 9)), rel=0.02)
    assert weight.mean().abs().item() < 1e-3
    stem = paper_backbone.conv1.weight
    assert stem.std().item() == pytest.approx(math.sqrt(2.0 / (64 * 49)), rel=0.05)
    for module in paper_backbone.modules():
        if isinstance(module, nn.BatchNorm2d):
            assert (module.weight == 1).all() and (module.bias == 0).all()


def test_backward_reaches_every_parameter():
    model = ResNet18(in_channels=4, width=8)
    model(torch.randn(2, 4, 32, 32)).square().sum().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in model.parameters())


def test_bad_input_is_rejected():
    model = ResNet18(in_channels=4, width=8)
    with pytest.raises(ValueError, match=r"\(B, 4, H, W\)"):
        model(torch.randn(2, 3, 32, 32))
    with pytest.raises(ValueError):
        ResNet18(in_channels=0)
