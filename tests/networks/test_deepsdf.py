"""DeepSDF's network against its published description: layer sizes, the skip input, weight norm,
dropout, tanh."""

import pytest
import torch
from torch.nn.utils import parametrize

from networks.deepsdf import PAPER_DEEPSDF, TINY_DEEPSDF, DeepSDF, DeepSDFConfig

SMALL = DeepSDFConfig(latent_dim=5, hidden_dim=16, num_layers=6, skip_layers=(3,))


def linear(fan_in, fan_out, weight_norm=True):
    # weight, bias, the norm's gain g
    return fan_in * fan_out + fan_out + (fan_out if weight_norm else 0)


def test_the_default_network_is_deepsdfs_published_one():
    model = DeepSDF()
    assert model.config == PAPER_DEEPSDF and PAPER_DEEPSDF.latent_dim == 256
    # [z, x] = 259 → 512 → 512 → 512 → 253 (so that layer 4 sees 253 + 259 = 512) → 512 × 4 → 1
    expected = (
        linear(259, 512)
        + 2 * linear(512, 512)
        + linear(512, 253)
        + 4 * linear(512, 512)
        + linear(512, 1, weight_norm=False)
    )
    assert sum(p.numel() for p in model.parameters()) == expected
    assert len(model.hidden) == 8 and model.hidden[4].in_features == 512
    assert (TINY_DEEPSDF.latent_dim, TINY_DEEPSDF.hidden_dim, TINY_DEEPSDF.skip_layers) == (
        64,
        128,
        (4,),
    )
    assert PAPER_DEEPSDF.dropout == 0.2 and PAPER_DEEPSDF.weight_norm and PAPER_DEEPSDF.final_tanh


def test_the_skip_layer_receives_the_network_input():
    torch.manual_seed(0)
    model = DeepSDF(SMALL).eval()
    seen = {}
    model.hidden[3].register_forward_pre_hook(
        lambda module, args: seen.setdefault("input", args[0])
    )
    latent, points = torch.randn(2, 5), torch.randn(2, 7, 3)
    model(latent, points)
    # (16 − 8) features of layer 2, then the 8 input values
    assert seen["input"].shape == (
        2,
        7,
        16,
    )
    torch.testing.assert_close(seen["input"][..., -8:-3], latent[:, None].expand(-1, 7, -1))
    torch.testing.assert_close(seen["input"][..., -3:], points)


def test_forward_matches_a_hand_written_mlp():
    """Reference: relu after each hidden layer, the input concatenated before layer 3, tanh on the
    output."""
    torch.manual_seed(1)
    model = DeepSDF(SMALL).eval()
    latent, points = torch.randn(3, 5), torch.randn(3, 4, 3)
    inputs = torch.cat([latent[:, None].expand(-1, 4, -1), points], -1)
    x = inputs
    for index, layer in enumerate(model.hidden):
        if index == 3:
            x = torch.cat([x, inputs], -1)
        x = torch.relu(x @ layer.weight.T + layer.bias)
    expected = torch.tanh(x @ model.output.weight.T + model.output.bias)[..., 0]
    torch.testing.assert_close(model(latent, points), expected)


def test_every_hidden_layer_is_weight_normalised_and_the_output_is_not():
    model = DeepSDF(SMALL)
    for layer in model.hidden:
        assert parametrize.is_parametrized(layer, "weight")
        gain, direction = (
            layer.parametrizations.weight.original0,
            layer.parametrizations.weight.original1,
        )
        torch.testing.assert_close(
            layer.weight, gain * direction / direction.norm(dim=1, keepdim=True)
        )
    assert not parametrize.is_parametrized(model.output, "weight")
    plain = DeepSDF(
        DeepSDFConfig(
            latent_dim=5, hidden_dim=16, num_layers=6, skip_layers=(3,), weight_norm=False
        )
    )
    assert not any(parametrize.is_parametrized(layer) for layer in plain.hidden)


def test_dropout_acts_in_training_mode_only():
    torch.manual_seed(2)
    model = DeepSDF(SMALL)
    latent, points = torch.randn(1, 5), torch.randn(1, 200, 3)
    model.train()
    assert not torch.allclose(model(latent, points), model(latent, points))
    model.eval()
    torch.testing.assert_close(model(latent, points), model(latent, points))
    no_dropout = DeepSDF(
        DeepSDFConfig(latent_dim=5, hidden_dim=16, num_layers=6, skip_layers=(3,), dropout=0.0)
    )
    no_dropout.train()
    torch.testing.assert_close(no_dropout(latent, points), no_dropout(latent, points))


def test_the_output_goes_through_a_tanh():
    torch.manual_seed(4)
    model = DeepSDF(SMALL).eval()
    plain = DeepSDF(
        DeepSDFConfig(latent_dim=5, hidden_dim=16, num_layers=6, skip_layers=(3,), final_tanh=False)
    )
    plain.load_state_dict(model.state_dict())
    with torch.no_grad():
        for network in (model, plain):
            network.output.bias.fill_(3.0)
    latent, points = torch.randn(1, 5), torch.randn(1, 6, 3)
    raw = plain.eval()(latent, points)
    assert (raw.abs() > 1.0).all()
    torch.testing.assert_close(model(latent, points), torch.tanh(raw))


def test_the_field_of_one_latent_matches_the_batched_network_and_passes_gradients():
    torch.manual_seed(3)
    model = DeepSDF(SMALL).eval()
    latent = torch.randn(5, requires_grad=True)
    points = torch.randn(9, 3)
    sdf = model.sdf_of(latent)
    values = sdf(points)
    assert values.shape == (9,)
    torch.testing.assert_close(values, model(latent[None], points[None])[0])
    values.sum().backward()
    assert latent.grad is not None and latent.grad.abs().sum() > 0
    with pytest.raises(ValueError, match=r"points \(N, 3\)"):
        sdf(points[None])
    with pytest.raises(ValueError, match=r"one latent \(5,\)"):
        model.sdf_of(torch.zeros(1, 5))


def test_bad_sizes_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="hidden_dim .* must exceed latent_dim \\+ 3"):
        DeepSDFConfig(latent_dim=64, hidden_dim=64)
    with pytest.raises(ValueError, match="skip_layers must lie in 1 … num_layers - 1"):
        DeepSDFConfig(num_layers=4, skip_layers=(4,))
    with pytest.raises(ValueError, match="latent must be"):
        DeepSDF(SMALL)(torch.zeros(2, 4), torch.zeros(2, 3, 3))


PLAIN_TWO_SKIPS = DeepSDFConfig(
    latent_dim=5,
    hidden_dim=16,
    num_layers=6,
    skip_layers=(1, 4),
    weight_norm=False,
    final_tanh=False,
)


def perturbed(config, seed):
    """A network whose weight norms' gains differ from the directions' norms (at initialisation they
    are equal, which would hide a field that skipped the normalisation), in eval mode."""
    torch.manual_seed(seed)
    model = DeepSDF(config).eval()
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.mul_(1.5 + torch.rand_like(parameter))
    return model


@pytest.mark.parametrize("config", [TINY_DEEPSDF, PLAIN_TWO_SKIPS], ids=["tiny", "plain_two_skips"])
def test_the_folded_field_equals_the_network(config):
    model = perturbed(config, 5)
    latent, points = torch.randn(config.latent_dim), torch.randn(500, 3) * 0.5
    values = model.sdf_of(latent)(points)
    expected = model(latent[None], points[None])[0]
    assert expected.std() > 1e-2  # not a constant field
    # rtol: the plain network's values, without the tanh, reach ~2, where 1e-6 is a few float32
    # steps
    torch.testing.assert_close(values, expected, atol=1e-6, rtol=1e-6)


def test_the_folded_field_drops_out_as_the_network_does_in_training_mode():
    model = perturbed(SMALL, 6).train()
    latent, points = torch.randn(5), torch.randn(300, 3) * 0.5
    sdf = model.sdf_of(latent)
    torch.manual_seed(7)
    expected = model(latent[None], points[None])[0]
    torch.manual_seed(7)
    # the same masks, drawn in the same order
    torch.testing.assert_close(sdf(points), expected, atol=1e-6, rtol=0)
    model.eval()
    torch.testing.assert_close(sdf(points), model(latent[None], points[None])[0], atol=1e-6, rtol=0)


@pytest.mark.parametrize("config", [TINY_DEEPSDF, PLAIN_TWO_SKIPS], ids=["tiny", "plain_two_skips"])
def test_the_folded_field_passes_the_networks_gradients(config):
    model = perturbed(config, 8)
    latent, points = torch.randn(config.latent_dim), torch.randn(400, 3) * 0.5
    weights = torch.randn(400)

    def gradients(values_of):
        model.zero_grad()
        leaf = latent.clone().requires_grad_(True)
        (values_of(leaf) * weights).sum().backward()
        return leaf.grad, {name: p.grad.clone() for name, p in model.named_parameters()}

    folded_latent, folded = gradients(lambda leaf: model.sdf_of(leaf)(points))
    latent_grad, expected = gradients(lambda leaf: model(leaf[None], points[None])[0])
    assert latent_grad.abs().sum() > 0
    torch.testing.assert_close(folded_latent, latent_grad, atol=1e-5, rtol=0)
    assert folded.keys() == expected.keys()
    for (
        name
    ) in expected:  # every layer: the folded first and skip layers, the plain ones, the output
        # rtol: sums over 400 points, these gradients reach ~15
        torch.testing.assert_close(folded[name], expected[name], atol=1e-5, rtol=1e-5, msg=name)


def test_the_folded_fields_latent_graph_survives_point_gradients_and_no_grad_creation():
    """A tracer takes normals by a gradient w.r.t. the points, then back-propagates its loss to the
    latent; a field created under no_grad still passes gradients to the latent when called with
    autograd on."""
    model = perturbed(SMALL, 9)
    latent = torch.randn(5, requires_grad=True)
    points = torch.randn(50, 3, requires_grad=True)
    sdf = model.sdf_of(latent)
    # frees its graph, not the folded quantities'
    (normals,) = torch.autograd.grad(sdf(points).sum(), points)
    assert normals.abs().sum() > 0
    sdf(points.detach()).sum().backward()
    expected = torch.autograd.grad(model(latent[None], points[None].detach())[0].sum(), latent)[0]
    torch.testing.assert_close(latent.grad, expected, atol=1e-5, rtol=0)
    with torch.no_grad():
        late = model.sdf_of(latent)
        assert not late(points).requires_grad
    latent.grad = None
    late(points.detach()).sum().backward()
    torch.testing.assert_close(latent.grad, expected, atol=1e-5, rtol=0)


def test_the_folded_field_normalises_the_weights_once_not_per_call(monkeypatch):
    calls = []
    weight_norm = torch._weight_norm
    monkeypatch.setattr(torch, "_weight_norm", lambda *args: calls.append(1) or weight_norm(*args))
    model = perturbed(SMALL, 10)
    latent, points = torch.randn(5), torch.randn(20, 3)
    model(latent[None], points[None])
    # the patch sees the parametrisation: forward normalises every layer
    assert len(calls) == SMALL.num_layers
    sdf = model.sdf_of(latent)
    assert len(calls) == 2 * SMALL.num_layers
    for _ in range(3):
        sdf(points)
    assert len(calls) == 2 * SMALL.num_layers
