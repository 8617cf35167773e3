import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from estimation.transposer_losses import LossWeights, transposer_loss
from geometry.rotations import SYMMETRY_LABELS
from networks.estimate import Estimate


def targets(labels, seed=0, dtype=torch.float32):
    rotation = torch.from_numpy(Rotation.random(len(labels), random_state=seed).as_matrix()).to(
        dtype
    )
    generator = torch.Generator().manual_seed(seed)
    return {
        "rotation": rotation,
        "translation": torch.randn(len(labels), 3, generator=generator, dtype=dtype),
        "scale": torch.rand(len(labels), 3, generator=generator, dtype=dtype) * 0.4 + 0.8,
        "latent": torch.randn(len(labels), 8, generator=generator, dtype=dtype),
        "symmetry": torch.tensor([SYMMETRY_LABELS.index(label) for label in labels]),
    }


def brute_force_red_loss(d_r, rotation, label):
    """min over the enumerated symmetry rotations about the object's y axis, written with scipy."""
    order = {"__SYM_NONE": 1, "__SYM_ROTATE_UP_2": 2, "__SYM_ROTATE_UP_4": 4}.get(label)
    if order is None:  # INF: the red axis is not a target
        return 0.0
    losses = []
    for k in range(order):
        turned = rotation @ Rotation.from_euler("y", 2 * math.pi * k / order).as_matrix()
        red = turned[:, 0]
        losses.append(1 - d_r @ red / (np.linalg.norm(d_r) * np.linalg.norm(red)))
    return min(losses)


@pytest.mark.parametrize("label", SYMMETRY_LABELS)
def test_red_axis_loss_matches_enumerated_symmetry_rotations(label):
    target = targets([label] * 64, seed=1)
    generator = torch.Generator().manual_seed(2)
    d_r = torch.randn(64, 3, generator=generator)
    zero = torch.zeros(64, 3)
    terms = transposer_loss(
        Estimate(zero, target["rotation"][..., 1], d_r, target["scale"], target["latent"]), target
    )
    expected = np.mean(
        [
            brute_force_red_loss(
                d_r[i].double().numpy(), target["rotation"][i].double().numpy(), label
            )
            for i in range(64)
        ]
    )
    assert terms["r"].item() == pytest.approx(expected, abs=1e-5)
    assert terms["g"].item() == pytest.approx(0.0, abs=1e-6)


def test_turned_estimates_of_symmetric_objects_cost_nothing():
    target = targets(
        ["__SYM_NONE", "__SYM_ROTATE_UP_2", "__SYM_ROTATE_UP_4", "__SYM_ROTATE_UP_INF"], seed=3
    )
    rotation, scale = target["rotation"], target["scale"]
    # the 180° turn for UP_2 and the 90° turn for UP_4 (x and z scales swap), an arbitrary axis for
    # INF
    d_r = torch.stack(
        [rotation[0, :, 0], -rotation[1, :, 0], -rotation[2, :, 2], torch.tensor([0.3, -0.2, 0.9])]
    )
    s = torch.stack([scale[0], scale[1], scale[2, [2, 1, 0]], scale[3]])
    terms = transposer_loss(
        Estimate(target["translation"], rotation[..., 1], d_r, s, target["latent"]), target
    )
    for name in ("p", "g", "r", "s", "z"):
        assert terms[name].item() == pytest.approx(0.0, abs=1e-6), name
    # the same turn is an error for an asymmetric object: 1 - cos(180°) = 2
    none = targets(["__SYM_NONE"], seed=3)
    flipped = transposer_loss(
        Estimate(
            none["translation"],
            none["rotation"][..., 1],
            -none["rotation"][:, :, 0],
            none["scale"],
            none["latent"],
        ),
        none,
    )
    assert flipped["r"].item() == pytest.approx(2.0, abs=1e-6)


def test_weights_combine_the_terms():
    target = targets(["__SYM_NONE", "__SYM_NONE"], seed=4)
    p = target["translation"] + torch.tensor([[0.1, 0.0, 0.0], [0.0, 0.2, 0.0]])
    weights = LossWeights(p=10.0, g=1.0, r=0.1, s=1.0, z=1.0)
    terms = transposer_loss(
        Estimate(
            p,
            target["rotation"][..., 1],
            target["rotation"][..., 0],
            target["scale"] * 1.1,
            target["latent"] + 0.5,
        ),
        target,
        weights,
    )
    assert terms["p"].item() == pytest.approx((0.01 + 0.04) / 6)
    assert terms["z"].item() == pytest.approx(0.25)
    expected_s = ((target["scale"] * 0.1) ** 2).mean().item()
    assert terms["s"].item() == pytest.approx(expected_s, rel=1e-5)
    total = 10 * terms["p"] + terms["g"] + 0.1 * terms["r"] + terms["s"] + terms["z"]
    assert terms["loss"].item() == pytest.approx(total.item())


def test_the_270_degree_turn_of_a_four_fold_object_swaps_x_and_z_scales():
    target = targets(["__SYM_ROTATE_UP_4"], seed=5)
    rotation, scale = target["rotation"], target["scale"]
    d_r = rotation[:, :, 2]  # R R_y(270°) has red axis +z of R
    turned = Estimate(
        target["translation"], rotation[..., 1], d_r, scale[:, [2, 1, 0]], target["latent"]
    )
    terms = transposer_loss(turned, target)
    assert terms["r"].item() == pytest.approx(0.0, abs=1e-6) and terms["s"].item() == pytest.approx(
        0.0, abs=1e-6
    )


def test_float64_inputs_and_the_up_axis_term_per_sample():
    labels = ["__SYM_NONE", "__SYM_ROTATE_UP_2", "__SYM_ROTATE_UP_4", "__SYM_NONE"]
    target = targets(labels, seed=6, dtype=torch.float64)
    noise = torch.randn(4, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    d_g = target["rotation"][..., 1] + noise
    terms = transposer_loss(
        Estimate(
            target["translation"],
            d_g,
            target["rotation"][..., 0],
            target["scale"],
            target["latent"],
        ),
        target,
    )
    expected = np.mean(
        [
            1
            - d_g[i].numpy() @ target["rotation"][i, :, 1].numpy() / np.linalg.norm(d_g[i].numpy())
            for i in range(4)
        ]
    )
    assert terms["g"].dtype == torch.float64 and terms["g"].item() == pytest.approx(
        expected, rel=1e-10
    )
