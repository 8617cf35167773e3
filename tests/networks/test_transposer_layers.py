"""T-Fixup initialisation (Huang et al. 2020, Algorithm 1) of TransPoser's layers, checked against
the formulas."""

import math

import pytest
import torch
from torch import nn

from networks.transposer import TransPoser
from networks.transposer_config import TransPoserConfig
from networks.transposer_layers import tfixup_scales


def check_uniform(weight, fan_in, fan_out, factor):
    """Xavier-uniform times ``factor``: U(-b, b) with b = factor * sqrt(6 / (fan_in + fan_out)).
    With tens of thousands of samples the largest |w| is within 0.5 % of b, and the std is b /
    sqrt(3)."""
    bound = factor * math.sqrt(6.0 / (fan_in + fan_out))
    largest = weight.abs().max().item()
    assert largest <= bound * (1 + 1e-6)
    assert largest >= 0.995 * bound, (largest, bound)
    assert weight.std().item() == pytest.approx(bound / math.sqrt(3.0), rel=0.02)


def check_normal(weight, std, rel):
    assert weight.std().item() == pytest.approx(std, rel=rel)
    assert abs(weight.mean().item()) < 4 * std / math.sqrt(weight.numel())
    assert weight.abs().max().item() > 3 * std  # Gaussian tails, not a uniform


@pytest.mark.parametrize("layers", [(3, 3), (1, 2)])
def test_tfixup_scales_follow_the_formulas(layers):
    n, m = layers
    d, ff = 256, 1024
    config = TransPoserConfig(
        latent_dim=16,
        d_model=d,
        d_ff=ff,
        attention_heads=8,
        encoder_layers=n,
        decoder_layers=m,
        backbone_width=4,
        head_hidden=16,
    )
    torch.manual_seed(0)
    model = TransPoser(config)
    encoder_factor = 0.67 * n ** (-1 / 4)  # Huang et al. 2020, Algorithm 1
    decoder_factor = (9 * m) ** (-1 / 4)

    def check_attention(attention, factor):
        q, k, v = attention.in_proj_weight.detach().chunk(3)
        check_uniform(q, d, d, 1.0)  # query and key projections: plain Xavier
        check_uniform(k, d, d, 1.0)
        check_uniform(v, d, d, factor)
        check_uniform(attention.out_proj.weight.detach(), d, d, factor)
        assert (attention.in_proj_bias == 0).all() and (attention.out_proj.bias == 0).all()

    for layer in model.encoder_layers:
        check_attention(layer.self_attn, encoder_factor)
        check_uniform(layer.linear1.weight.detach(), d, ff, encoder_factor)
        check_uniform(layer.linear2.weight.detach(), ff, d, encoder_factor)
        assert (layer.linear1.bias == 0).all() and (layer.linear2.bias == 0).all()
    for layer in model.decoder_layers:
        check_attention(layer.self_attn, decoder_factor)
        check_attention(layer.cross_attn, decoder_factor)
        check_uniform(layer.linear1.weight.detach(), d, ff, decoder_factor)
        check_uniform(layer.linear2.weight.detach(), ff, d, decoder_factor)
    # input embeddings N(0, d^-1/2); the decoder's times (9M)^-1/4
    check_normal(model.encoder_token_proj.weight.detach(), d**-0.5, rel=0.02)
    check_normal(model.decoder_token_proj.weight.detach(), d**-0.5 * decoder_factor, rel=0.02)
    check_normal(model.current_view_proj.weight.detach(), d**-0.5 * decoder_factor, rel=0.02)
    check_normal(model.camera_pe.weight.detach(), d**-0.5, rel=0.08)  # 7 x 256 samples only
    for projection in (model.encoder_token_proj, model.decoder_token_proj, model.current_view_proj):
        assert (projection.bias == 0).all()
    # the backbone keeps ResNet's init, the heads theirs (Delta s = Softplus(log(e - 1)) = 1 for
    # zero input)
    assert all((bn.weight == 1).all() for bn in model.modules() if isinstance(bn, nn.BatchNorm2d))
    s_bias = model.update_heads.mlps["s"][-1].bias
    torch.testing.assert_close(nn.functional.softplus(s_bias), torch.ones(3))
    assert tuple(round(x, 12) for x in tfixup_scales(n, m)) == (
        round(encoder_factor, 12),
        round(decoder_factor, 12),
    )
