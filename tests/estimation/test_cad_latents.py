"""CAD latents: the fit lowers supplement A.4's objective; the cache reuses, refits and separates
DeepDDFs."""

from dataclasses import replace

import torch
import trimesh

from estimation.cad_latents import (
    CadFitSettings,
    CadLatentCache,
    deepddf_fingerprint,
    fit_cad_latent,
    render_octahedron_views,
)
from estimation.deepddf_losses import inverse_ray_distance
from geometry.cameras import pixel_rays
from networks.deepddf import DeepDDF
from networks.deepddf_config import TINY_DEEPDDF
from networks.deepddf_rendering import query_camera_rays

SETTINGS = CadFitSettings(image_size=16, steps=15, lr=1e-2)


def box_mesh() -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents=(0.3, 0.5, 0.2))
    return trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)


def objective(model: DeepDDF, latent: torch.Tensor, views: dict) -> float:
    """λ_d · mean |inverse distance error| over the six views + λ_r ‖z‖, written out
    independently."""
    size = views["depth"].shape[-1]
    target = inverse_ray_distance(views["depth"], views["mask"], views["intrinsics"]).reshape(6, -1)
    directions, _ = pixel_rays(views["intrinsics"], size, size)
    with torch.no_grad():
        predicted = query_camera_rays(
            model, latent.expand(6, -1), views["cam_to_obj"], directions.reshape(6, -1, 3)
        ).inverse
    return float(10.0 * (predicted - target).abs().mean() + latent.norm())


def test_views_look_at_the_mesh_from_six_sides():
    views = render_octahedron_views(box_mesh(), SETTINGS)
    assert views["depth"].shape == (6, 16, 16) and views["mask"].shape == (6, 16, 16)
    assert views["mask"].any(dim=(1, 2)).all()
    eyes = views["cam_to_obj"][:, :3, 3]
    torch.testing.assert_close(eyes.norm(dim=-1), torch.ones(6))
    # the box's half extents along the viewing axis: the nearest surface is 1 − half extent away
    centre_depth = views["depth"][:, 7:9, 7:9].mean(dim=(1, 2))
    torch.testing.assert_close(
        centre_depth, 1.0 - torch.tensor([0.15, 0.15, 0.25, 0.25, 0.1, 0.1]), atol=0.01, rtol=0
    )


def test_fit_lowers_the_objective():
    torch.manual_seed(0)
    model = DeepDDF(TINY_DEEPDDF).eval()
    start = torch.randn(TINY_DEEPDDF.latent_dim) * 0.1
    views = render_octahedron_views(box_mesh(), SETTINGS)
    fitted = fit_cad_latent(model, box_mesh(), start, SETTINGS)
    assert fitted.shape == start.shape and not fitted.requires_grad
    assert objective(model, fitted, views) < objective(model, start, views) - 1e-3


def test_cache_reuses_refits_and_keys_by_the_deepddf(tmp_path):
    torch.manual_seed(0)
    model = DeepDDF(TINY_DEEPDDF).eval()
    start = torch.zeros(TINY_DEEPDDF.latent_dim)
    cache = CadLatentCache(tmp_path, model, SETTINGS)
    first = cache.latent("03001627_abc", box_mesh(), start)
    assert cache.path("03001627_abc").is_file() and (cache.fitted, cache.reused) == (1, 0)
    again = CadLatentCache(tmp_path, model, SETTINGS).latent("03001627_abc", box_mesh(), start)
    torch.testing.assert_close(again, first)
    other_settings = CadLatentCache(tmp_path, model, replace(SETTINGS, steps=3))
    other_settings.latent("03001627_abc", box_mesh(), start)
    assert other_settings.fitted == 1  # refitted: the file was made with other settings
    changed = DeepDDF(TINY_DEEPDDF).eval()
    assert deepddf_fingerprint(changed) != deepddf_fingerprint(model)
    changed.load_state_dict(model.state_dict())
    assert deepddf_fingerprint(changed) == deepddf_fingerprint(model)
    with torch.no_grad():
        next(changed.parameters()).add_(1e-3)
    assert CadLatentCache(tmp_path, changed, SETTINGS).folder != cache.folder
    assert not list(tmp_path.rglob("*.partial"))
