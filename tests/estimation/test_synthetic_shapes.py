"""Latent augmentation: mixed latents lie on the segments, and replaced trajectories carry DeepDDF's
rendering of their new latent at the true pose, through their own cameras (procedural chairs, a
latent-dependent stand-in DeepDDF)."""

from dataclasses import replace

import pytest
import torch
from torch.utils.data import default_collate

from datamodules.trajectories import TrajectoryDataModule
from estimation.loop import Views
from estimation.synthetic_shapes import mix_latents, synthetic_shape_views
from geometry.transforms import invert_affine, sim3_matrix
from networks.deepddf import DeepDDF
from networks.deepddf_config import DeepDDFConfig
from networks.deepddf_rendering import render_depth
from networks.estimate import Estimate

CONFIG = DeepDDFConfig(
    latent_dim=4,
    decoder_fc_dim=16,
    num_upsamplings=1,
    samples_per_ray=4,
    first_dim=8,
    hidden_dim=16,
    num_layers=3,
    skip_layer=3,
    use_voxel_grid=False,
    hit_threshold=0.0,
)


class LatentDistanceDDF(DeepDDF):
    """A stand-in that puts the surface at distance ``latent[0]`` from every entry point."""

    def forward(self, latent, entry, direction, grid=None):
        return (1.0 / latent[:, :1]).expand(entry.shape[:-1])


@pytest.fixture(scope="module")
def views_and_truth():
    data = TrajectoryDataModule(
        num_procedural=12,
        image_size=48,
        views_per_trajectory=3,
        val_trajectories_per_instance=1,
        batch_size=2,
    )
    data.setup("fit")
    items = default_collate([data.val_set[0], data.val_set[1]])
    # the second trajectory has a padded view
    valid = torch.tensor([[True, True, True], [True, True, False]])
    views = Views(items["depth"], items["mask"], items["intrinsics"], items["cam_to_world"], valid)
    truth = Estimate.from_pose(
        items["rotation"],
        items["scale"],
        items["translation"],
        torch.tensor([[0.85, 0.1, 0.2, 0.3], [0.95, -0.1, 0.0, 0.5]]),
    )
    return views, truth


def test_mixed_latents_lie_on_the_segment_to_a_table_row():
    latent = torch.randn(64, 5, dtype=torch.float64)
    row = torch.randn(1, 5, dtype=torch.float64)
    mixed = mix_latents(latent, row, torch.Generator().manual_seed(0))
    alpha = ((mixed - latent) * (row - latent)).sum(-1) / (row - latent).pow(2).sum(-1)
    torch.testing.assert_close(mixed, latent + alpha[:, None] * (row - latent))
    assert (alpha >= 0).all() and (alpha <= 1).all() and alpha.std() > 0.2


def test_replaced_trajectories_show_deepddf_at_the_true_pose(views_and_truth):
    views, truth = views_and_truth
    model = LatentDistanceDDF(replace(CONFIG, surface_radius=0.55)).eval()
    table = torch.tensor([[0.9, 1.0, 1.0, 1.0]])
    synthetic, latent, replaced = synthetic_shape_views(
        model, views, truth, table, fraction=1.0, generator=torch.Generator().manual_seed(1)
    )
    assert replaced.all()
    assert not torch.equal(latent, truth.z) and (latent[:, 0] - 0.9).abs().max() <= 0.05
    world_to_obj = invert_affine(sim3_matrix(truth.rotation(), truth.s, truth.p))
    height, width = views.depth.shape[-2:]
    for b in range(2):
        for k in range(3):
            if not views.valid[b, k]:  # padded views keep their (unused) content
                assert torch.equal(synthetic.depth[b, k], views.depth[b, k])
                continue
            expected = render_depth(
                model,
                latent[b][None],
                views.intrinsics[b, k][None],
                (world_to_obj[b] @ views.cam_to_world[b, k])[None],
                height,
                width,
            )
            assert expected.mask.float().mean() >= 0.02
            torch.testing.assert_close(
                synthetic.depth[b, k], expected.depth[0].to(views.depth.dtype)
            )
            assert torch.equal(synthetic.mask[b, k], expected.mask[0].to(views.mask.dtype))
            assert not torch.equal(synthetic.mask[b, k], views.mask[b, k])


def test_trajectories_keep_their_real_views_when_fraction_is_0_or_deepddf_sees_too_little(
    views_and_truth,
):
    views, truth = views_and_truth
    table = torch.tensor([[0.9, 1.0, 1.0, 1.0]])
    visible = LatentDistanceDDF(replace(CONFIG, surface_radius=0.55)).eval()
    tiny_object = LatentDistanceDDF(
        replace(CONFIG, surface_radius=0.02)
    ).eval()  # hits within 0.02 of the centre
    for model, fraction in ((visible, 0.0), (tiny_object, 1.0)):
        synthetic, latent, replaced = synthetic_shape_views(model, views, truth, table, fraction)
        assert not replaced.any()
        assert torch.equal(latent, truth.z)
        assert torch.equal(synthetic.depth, views.depth) and torch.equal(synthetic.mask, views.mask)
