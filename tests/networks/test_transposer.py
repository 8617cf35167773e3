import inspect
import io
import time
from dataclasses import replace

import pytest
import torch
from torch import nn

from estimation.guards import guarded
from geometry.rotations import random_rotations
from networks.estimate import Estimate, Update, apply_update
from networks.resnet import ResNet18
from networks.transposer import TransPoser, view_attention
from networks.transposer_config import PAPER_TRANSPOSER, TINY_TRANSPOSER, TransPoserConfig
from networks.value_checks import VARIABLE

# small enough for the CPU, dropout off so train-mode outputs are deterministic
SMALL = TransPoserConfig(
    latent_dim=8,
    d_model=32,
    d_ff=64,
    attention_heads=4,
    encoder_layers=2,
    decoder_layers=2,
    backbone_width=4,
    head_hidden=16,
    dropout=0.0,
)
SIZE = 32  # image side: the ResNet's last stage is 1x1


def names(model):
    return [name for name, _ in model.named_parameters()]


def count(module):
    return sum(p.numel() for p in module.parameters())


def make_inputs(batch, views, config=SMALL, size=SIZE, seed=0):
    g = torch.Generator().manual_seed(seed)
    channels = config.image_channels

    def images():
        return torch.randn(batch, views, channels, size, size, generator=g)

    return images(), images(), images(), torch.randn(batch, views, 7, generator=g)


def make_estimate(batch, latent_dim=SMALL.latent_dim, seed=0):
    g = torch.Generator().manual_seed(seed)
    rotation = random_rotations(batch, generator=g)
    return Estimate.from_pose(
        rotation,
        0.7 + 0.6 * torch.rand(batch, 3, generator=g),
        torch.rand(batch, 3, generator=g) - 0.5,
        torch.randn(batch, latent_dim, generator=g),
    )


def model_of(config=SMALL, seed=0):
    """A TransPoser whose heads' last layers are random (as after training), so that outputs depend
    on inputs; at initialisation they are zero (the identity update, see
    test_untrained_network_keeps_the_estimate)."""
    torch.manual_seed(seed)
    model = TransPoser(config)
    with torch.no_grad():
        for head in model.update_heads.mlps.values():
            torch.nn.init.normal_(head[-1].weight, std=0.1)
    return model


def test_untrained_network_keeps_the_estimate():
    torch.manual_seed(0)
    model = TransPoser(SMALL).eval()
    estimate = make_estimate(2)
    with torch.no_grad():
        update = model(*make_inputs(2, 3), torch.ones(2, 3, dtype=torch.bool), estimate).update
    new = apply_update(estimate, update)
    for name in ("p", "d_g", "d_r", "s", "z"):
        torch.testing.assert_close(getattr(new, name), getattr(estimate, name))


def assert_updates_close(a: Update, b: Update, **tolerance):
    for x, y in zip(a.as_tuple(), b.as_tuple(), strict=True):
        torch.testing.assert_close(x, y, **tolerance)


def take(inputs, rows, views):
    """The sub-batch ``rows`` with the views ``views`` of (B, K, ...) inputs."""
    return tuple(x[rows][:, views] for x in inputs)


# ------------------------------------------------------------------------------------ config /
# structure


def test_paper_defaults_and_sizes():
    c = PAPER_TRANSPOSER
    assert (c.latent_dim, c.d_model, c.d_ff, c.attention_heads, c.dropout) == (
        256,
        256,
        1024,
        8,
        0.1,
    )
    assert (c.encoder_layers, c.decoder_layers, c.backbone_width, c.head_hidden) == (3, 3, 64, 256)
    assert c.use_decoder and c.use_nocs and c.use_camera_pe and c.use_current_view_token
    model = TransPoser(c)
    d, ff, feature = 256, 1024, 3 * 512
    attention = 3 * d * d + 3 * d + d * d + d  # packed q, k, v + output projection
    feed_forward = d * ff + ff + ff * d + d
    assert count(model.features.backbone) == count(ResNet18(4, 64))
    assert model.features.feature_dim == feature
    assert len(model.encoder_layers) == 3 and len(model.decoder_layers) == 3
    assert all(count(layer) == attention + feed_forward for layer in model.encoder_layers)
    assert all(count(layer) == 2 * attention + feed_forward for layer in model.decoder_layers)
    for projection in (model.encoder_token_proj, model.decoder_token_proj, model.current_view_proj):
        assert count(projection) == feature * d + d
    # W_PE (7 x 256), transposed
    assert model.camera_pe.weight.shape == (d, 7) and model.camera_pe.bias is None
    head_inputs = {name: head[0].in_features for name, head in model.update_heads.mlps.items()}
    assert head_inputs == {"p": d + 3, "d_g": d + 3, "d_r": d + 3, "s": d + 3, "z": d + 256}
    head_outputs = {name: head[-1].out_features for name, head in model.update_heads.mlps.items()}
    assert head_outputs == {"p": 3, "d_g": 3, "d_r": 3, "s": 3, "z": 256}
    mlps = model.update_heads.mlps.values()
    assert all(head[0].out_features == 256 and isinstance(head[1], nn.LeakyReLU) for head in mlps)
    assert not any(isinstance(m, nn.LayerNorm) for m in model.modules())
    assert not any(
        isinstance(m, (nn.LayerNorm, nn.GroupNorm, nn.InstanceNorm1d))
        for m in TransPoser(SMALL).modules()
    )
    assert TINY_TRANSPOSER.latent_dim == 64  # TINY_DEEPDDF's latent size


def test_ablation_flags_change_what_is_built():
    full = names(TransPoser(SMALL))
    assert any("decoder" in n for n in full) and any("camera_pe" in n for n in full)
    assert any("current_view" in n for n in full)

    no_decoder = names(TransPoser(replace(SMALL, use_decoder=False)))
    assert not any("decoder" in n or "current_view" in n for n in no_decoder)
    assert any("encoder_layers" in n for n in no_decoder)

    no_pe = TransPoser(replace(SMALL, use_camera_pe=False))
    assert not any("camera_pe" in n for n in names(no_pe))
    assert count(TransPoser(SMALL)) - count(no_pe) == 7 * SMALL.d_model

    no_current = TransPoser(replace(SMALL, use_current_view_token=False))
    assert not any("current_view" in n for n in names(no_current)) and any(
        "decoder" in n for n in names(no_current)
    )
    feature = 3 * 8 * SMALL.backbone_width
    assert count(TransPoser(SMALL)) - count(no_current) == feature * SMALL.d_model + SMALL.d_model

    no_nocs = TransPoser(replace(SMALL, use_nocs=False))
    assert no_nocs.config.image_channels == 2
    assert no_nocs.features.backbone.conv1.weight.shape == (SMALL.backbone_width, 2, 7, 7)
    assert TransPoser(SMALL).features.backbone.conv1.weight.shape == (SMALL.backbone_width, 4, 7, 7)


def test_config_round_trips_through_a_weights_only_checkpoint():
    buffer = io.BytesIO()
    torch.save({"config": TINY_TRANSPOSER, "state_dict": TransPoser(SMALL).state_dict()}, buffer)
    buffer.seek(0)
    loaded = torch.load(buffer, weights_only=True)
    assert loaded["config"] == TINY_TRANSPOSER


def test_invalid_configs_are_rejected():
    with pytest.raises(ValueError, match="divisible"):
        TransPoserConfig(d_model=30, attention_heads=4)
    with pytest.raises(ValueError):
        TransPoserConfig(decoder_layers=0)
    TransPoserConfig(decoder_layers=0, use_decoder=False)  # no decoder: fine


# ------------------------------------------------------------------------------------------------
# forward


def test_shapes_for_one_to_five_views_and_fast_backward():
    torch.manual_seed(0)
    model = TransPoser(TINY_TRANSPOSER)
    z = TINY_TRANSPOSER.latent_dim
    previous = None
    start = time.perf_counter()
    for views in range(1, 6):
        observed, predicted, difference, condition = make_inputs(2, views, TINY_TRANSPOSER, size=64)
        mask = torch.ones(2, views, dtype=torch.bool)
        estimate = make_estimate(2, z)
        previous_mask = (
            None if previous is None else torch.ones(previous.shape[:2], dtype=torch.bool)
        )
        update, tokens, attention = model(
            observed, predicted, difference, condition, mask, estimate, previous, previous_mask
        )
        assert [t.shape for t in update.as_tuple()] == [(2, 3)] * 4 + [(2, z)]
        assert (update.s > 0).all()
        width = 3 * 8 * TINY_TRANSPOSER.backbone_width + 7
        assert tokens.shape == (2, views, width) == (2, views, model.query_input_dim)
        queries = views if previous is None else previous.shape[1] + 1  # + the current-view token
        assert attention.shape == (2, queries, views)
        new = apply_update(estimate, update)
        loss = sum(
            (x - y).square().mean()
            for x, y in zip(new.as_tuple(), estimate.as_tuple(), strict=True)
        )
        model.zero_grad()
        loss.backward()
        previous = tokens.detach()
    elapsed = time.perf_counter() - start
    # the last step (a previous step and a new view) used every parameter
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in model.parameters())
    assert elapsed < 10.0, elapsed  # five forward + backward passes of the tiny network


def test_attention_rows_are_distributions_over_valid_views():
    model = model_of().eval()
    observed, predicted, difference, condition = make_inputs(2, 4)
    mask = torch.tensor([[True, True, True, False], [True, True, True, True]])
    previous = torch.randn(2, 3, model.query_input_dim)
    previous_mask = torch.tensor([[True, True, False], [True, True, True]])
    with torch.no_grad():
        _, _, attention = model(
            observed,
            predicted,
            difference,
            condition,
            mask,
            make_estimate(2),
            previous,
            previous_mask,
        )
    # sample 0: 2 valid previous tokens, 3 views: a view was added; sample 1: 3 tokens, 4 views:
    # also added
    assert attention.shape == (2, 4, 4)
    valid_queries = torch.tensor([[True, True, False, True], [True, True, True, True]])
    torch.testing.assert_close(attention.sum(-1), valid_queries.float())
    assert (attention[0, :, 3] == 0).all()  # padded view
    weights = view_attention(attention)
    torch.testing.assert_close(weights.sum(-1), torch.ones(2))
    torch.testing.assert_close(weights[0], attention[0, [0, 1, 3]].mean(0))


def test_current_view_token_is_the_newest_view_projection():
    model = model_of().eval()
    observed, predicted, difference, condition = make_inputs(2, 3)
    mask = torch.tensor([[True, True, False], [True, True, True]])
    previous = torch.randn(2, 2, model.query_input_dim)
    # sample 0: 2 > 1 views; sample 1: 3 > 2
    previous_mask = torch.tensor([[True, False], [True, True]])
    with torch.no_grad():
        features = model.features(observed, predicted, difference, mask)
        tokens = torch.cat([features, condition], dim=-1)
        queries, query_mask = model._decoder_queries(tokens, mask, previous, previous_mask)
        newest = torch.stack([features[0, 1], features[1, 2]])
        newest_condition = torch.stack([condition[0, 1], condition[1, 2]])
        expected = (
            newest @ model.current_view_proj.weight.T
            + model.current_view_proj.bias
            + newest_condition @ model.camera_pe.weight.T
        )
        # the previous tokens [features, condition] become m^{t-1}_k through the decoder projection
        # and W_PE
        feature_dim = model.features.feature_dim
        expected_previous = (
            previous[1, :, :feature_dim] @ model.decoder_token_proj.weight.T
            + model.decoder_token_proj.bias
            + previous[1, :, feature_dim:] @ model.camera_pe.weight.T
        )
    assert queries.shape == (2, 3, SMALL.d_model)
    torch.testing.assert_close(queries[:, 2], expected)
    torch.testing.assert_close(queries[1, :2], expected_previous)
    assert (queries[0, 1] == 0).all()  # padded
    assert query_mask.tolist() == [[True, False, True], [True, True, True]]
    # no view added: the extra slot is padded; without the token there is no extra slot
    _, query_mask = model._decoder_queries(
        tokens, mask, previous[:, :2], torch.tensor([[True, True], [True, True]])
    )
    assert query_mask.tolist() == [[True, True, False], [True, True, True]]
    no_token = model_of(replace(SMALL, use_current_view_token=False)).eval()
    with torch.no_grad():
        queries, query_mask = no_token._decoder_queries(tokens, mask, previous, previous_mask)
    assert queries.shape == (2, 2, SMALL.d_model) and query_mask.tolist() == [
        [True, False],
        [True, True],
    ]


def test_first_step_queries_are_every_views_current_view_token():
    model = model_of().eval()
    no_token = model_of(replace(SMALL, use_current_view_token=False)).eval()
    observed, predicted, difference, condition = make_inputs(2, 3)
    mask = torch.tensor([[True, True, False], [True, True, True]])
    with torch.no_grad():
        features = model.features(observed, predicted, difference, mask)
        tokens = torch.cat([features, condition], dim=-1)
        queries, query_mask = model._decoder_queries(tokens, mask, None, None)
        expected = (
            features @ model.current_view_proj.weight.T
            + model.current_view_proj.bias
            + condition @ model.camera_pe.weight.T
        )
        no_token_features = no_token.features(observed, predicted, difference, mask)
        no_token_tokens = torch.cat([no_token_features, condition], dim=-1)
        plain, plain_mask = no_token._decoder_queries(no_token_tokens, mask, None, None)
        expected_plain = (
            no_token_features @ no_token.decoder_token_proj.weight.T
            + no_token.decoder_token_proj.bias
            + condition @ no_token.camera_pe.weight.T
        )
    assert torch.equal(query_mask, mask) and torch.equal(plain_mask, mask)
    torch.testing.assert_close(queries[mask], expected[mask])
    # without the token: the decoder projection
    torch.testing.assert_close(plain[mask], expected_plain[mask])
    assert (queries[~mask] == 0).all() and (plain[~mask] == 0).all()


@pytest.mark.parametrize("train", [False, True])
def test_padded_views_do_not_change_the_output(train):
    """A sample padded with garbage views (NaN images, conditions and previous tokens) gives the
    same output as the unpadded sample on its own."""
    model = model_of().train(train)
    observed, predicted, difference, condition = make_inputs(2, 5)
    estimate = make_estimate(2)
    previous = torch.randn(2, 5, model.query_input_dim)
    mask = torch.tensor([[True, True, True, False, False], [True] * 5])
    # sample 0 just added a view
    previous_mask = torch.tensor([[True, True, False, False, False], [True] * 5])
    for tensor in (observed, predicted, difference, condition):
        tensor[0, 3:] = float("nan")
    previous[0, 2:] = float("nan")

    def run(rows, views, previous_views):
        images = take((observed, predicted, difference, condition), rows, views)
        return model(
            *images,
            mask[rows][:, views],
            Estimate(*(t[rows] for t in estimate.as_tuple())),
            previous[rows][:, previous_views],
            previous_mask[rows][:, previous_views],
        )

    padded = run([0], slice(None), slice(None))  # batch of one, padded
    alone = run([0], slice(0, 3), slice(0, 2))  # the same sample, unpadded
    assert_updates_close(padded.update, alone.update, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(padded.query_inputs[:, :3], alone.query_inputs, atol=1e-5, rtol=1e-5)
    assert torch.isfinite(padded.query_inputs).all() and (padded.query_inputs[:, 3:] == 0).all()
    # attention: queries (2 previous, 3 padded, 1 current) vs (2 previous, 1 current)
    torch.testing.assert_close(
        padded.attention[:, [0, 1, 5]][..., :3], alone.attention, atol=1e-5, rtol=1e-5
    )
    # in eval mode BatchNorm does not mix the samples: batch the padded one with another
    if not train:
        batched = run([0, 1], slice(None), slice(None))
        assert_updates_close(
            Update(*(t[:1] for t in batched.update.as_tuple())), alone.update, atol=1e-5, rtol=1e-5
        )
        other = run([1], slice(None), slice(None))
        assert_updates_close(
            Update(*(t[1:] for t in batched.update.as_tuple())), other.update, atol=1e-5, rtol=1e-5
        )


def test_encoder_only_variant_is_invariant_to_the_order_of_views():
    model = model_of(replace(SMALL, use_decoder=False)).eval()
    inputs = make_inputs(2, 4)
    mask = torch.ones(2, 4, dtype=torch.bool)
    estimate = make_estimate(2)
    order = torch.tensor([2, 0, 3, 1])
    with torch.no_grad():
        update, tokens, attention = model(*inputs, mask, estimate)
        permuted = model(*(x[:, order] for x in inputs), mask, estimate)
    assert tokens is None and permuted.query_inputs is None
    assert_updates_close(update, permuted.update, atol=1e-5, rtol=1e-5)
    assert attention.shape == (2, 4, 4)  # the last encoder self-attention
    torch.testing.assert_close(
        permuted.attention, attention[:, order][:, :, order], atol=1e-6, rtol=1e-5
    )
    # previous tokens are ignored without a decoder
    with torch.no_grad():
        ignored = model(*inputs, mask, estimate, torch.randn(2, 3, 5))
    assert_updates_close(update, ignored.update)


def test_full_model_first_step_is_invariant_to_the_order_of_views():
    model = model_of().eval()
    inputs = make_inputs(1, 3)
    mask = torch.ones(1, 3, dtype=torch.bool)
    order = torch.tensor([1, 2, 0])
    with torch.no_grad():
        update, tokens, _ = model(*inputs, mask, make_estimate(1))
        permuted = model(*(x[:, order] for x in inputs), mask, make_estimate(1))
    assert_updates_close(update, permuted.update, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(permuted.query_inputs, tokens[:, order], atol=1e-5, rtol=1e-5)


def test_viewing_condition_and_previous_tokens_matter_only_when_built():
    inputs = list(make_inputs(1, 3))
    mask = torch.ones(1, 3, dtype=torch.bool)
    estimate = make_estimate(1)
    changed = inputs[:3] + [inputs[3] + 1.0]
    with torch.no_grad():
        full = model_of().eval()
        previous = torch.randn(1, 2, full.query_input_dim)
        assert not torch.allclose(
            full(*inputs, mask, estimate).update.p, full(*changed, mask, estimate).update.p
        )
        a = full(*inputs, mask, estimate, previous).update.p
        # momentum input
        assert not torch.allclose(a, full(*inputs, mask, estimate, previous + 1.0).update.p)
        no_pe = model_of(replace(SMALL, use_camera_pe=False)).eval()
        torch.testing.assert_close(
            no_pe(*inputs, mask, estimate).update.p, no_pe(*changed, mask, estimate).update.p
        )
        assert_updates_close(
            no_pe(*inputs[:3], None, mask, estimate).update, no_pe(*inputs, mask, estimate).update
        )
        # the heads see the current estimate
        moved = Estimate(estimate.p + 0.1, estimate.d_g, estimate.d_r, estimate.s, estimate.z)
        assert not torch.allclose(
            full(*inputs, mask, estimate).update.p, full(*inputs, mask, moved).update.p
        )


def test_no_nocs_variant_takes_two_channel_images():
    config = replace(SMALL, use_nocs=False)
    model = model_of(config).eval()
    inputs = make_inputs(1, 2, config)
    assert inputs[0].shape[2] == 2
    with torch.no_grad():
        update, _, _ = model(*inputs, torch.ones(1, 2, dtype=torch.bool), make_estimate(1))
    assert torch.isfinite(update.p).all()
    with pytest.raises(ValueError, match=r"observed must be \(B, K, 2, H, W\)"):
        model(*make_inputs(1, 2), torch.ones(1, 2, dtype=torch.bool), make_estimate(1))


def test_bad_input_gets_a_clear_error():
    model = model_of().eval()
    observed, predicted, difference, condition = make_inputs(2, 2)
    mask = torch.ones(2, 2, dtype=torch.bool)
    estimate = make_estimate(2)
    with pytest.raises(ValueError, match="at least one valid view"):
        model(
            observed,
            predicted,
            difference,
            condition,
            torch.tensor([[True, True], [False, False]]),
            estimate,
        )
    broken = predicted.clone()
    broken[1, 0, 0, 0, 0] = float("inf")
    with pytest.raises(ValueError, match="predicted images contain NaN or inf"):
        model(observed, broken, difference, condition, mask, estimate)
    with pytest.raises(ValueError, match="view_condition"):
        model(observed, predicted, difference, condition[..., :6], mask, estimate)
    with pytest.raises(ValueError, match="view_condition"):
        model(observed, predicted, difference, None, mask, estimate)
    with pytest.raises(ValueError, match="view_mask"):
        model(observed, predicted, difference, condition, mask.float(), estimate)
    with pytest.raises(ValueError, match="latent_dim"):
        model(observed, predicted, difference, condition, mask, make_estimate(2, latent_dim=5))
    with pytest.raises(ValueError, match="previous_query_inputs"):
        model(observed, predicted, difference, condition, mask, estimate, torch.randn(2, 2, 7))
    broken_tokens = torch.zeros(2, 2, model.query_input_dim)
    broken_tokens[0, 1, 5] = float("nan")
    with pytest.raises(ValueError, match="previous_query_inputs contain NaN"):
        model(observed, predicted, difference, condition, mask, estimate, broken_tokens)
    no_token = model_of(replace(SMALL, use_current_view_token=False)).eval()
    with pytest.raises(ValueError, match="no valid previous token"):
        no_token(
            observed,
            predicted,
            difference,
            condition,
            mask,
            estimate,
            torch.randn(2, 2, model.query_input_dim),
            torch.tensor([[True, True], [False, False]]),
        )


def test_without_the_value_checks_a_nan_input_is_still_caught_by_the_estimate_guard(monkeypatch):
    """The switch (networks/value_checks.py) drops the per-iteration value checks, not the shape
    checks; a NaN input then reaches the output, where the guard after the update names the
    iteration."""
    monkeypatch.setenv(VARIABLE, "0")
    model = model_of().eval()
    observed, predicted, difference, condition = make_inputs(2, 2)
    mask, estimate = torch.ones(2, 2, dtype=torch.bool), make_estimate(2)
    broken = predicted.clone()
    broken[1, 0] = float("nan")
    with torch.no_grad():
        update = model(observed, broken, difference, condition, mask, estimate).update
    assert not torch.isfinite(update.p[1]).all()  # not checked on the way in
    with pytest.raises(FloatingPointError, match="iteration 3: the estimate's p is not finite"):
        guarded(apply_update(estimate, update), 3)
    with pytest.raises(ValueError, match="view_condition"):  # shapes are still checked
        model(observed, predicted, difference, condition[..., :6], mask, estimate)


def test_forward_signature_is_documented_order():
    parameters = list(inspect.signature(TransPoser.forward).parameters)
    assert parameters == [
        "self",
        "observed",
        "predicted",
        "difference",
        "view_condition",
        "view_mask",
        "estimate",
        "previous_query_inputs",
        "previous_mask",
        "latent_direction",
    ]
