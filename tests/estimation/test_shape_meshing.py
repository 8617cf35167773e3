"""Meshes from depth views: a box seen from the six octahedron views comes back as a closed box of
its size."""

import torch
import trimesh

from estimation.cad_latents import CadFitSettings, render_octahedron_views
from estimation.shape_meshing import carve_occupancy, occupancy_mesh, shape_mesh
from networks.deepddf import DeepDDF
from networks.deepddf_config import TINY_DEEPDDF

EXTENTS = (0.3, 0.5, 0.2)


def box_views(size: int = 64) -> dict:
    box = trimesh.creation.box(extents=EXTENTS)
    return render_octahedron_views(
        trimesh.Trimesh(box.vertices, box.faces, process=False), CadFitSettings(image_size=size)
    )


def test_a_box_seen_from_six_sides_is_meshed_closed_at_its_size():
    views = box_views()
    occupancy = carve_occupancy(
        views["depth"], views["mask"], views["intrinsics"], views["cam_to_obj"], 48
    )
    voxel = 1.1 / 48
    mesh = occupancy_mesh(occupancy)
    assert mesh.is_watertight
    torch.testing.assert_close(
        torch.tensor(mesh.extents),
        torch.tensor(EXTENTS, dtype=torch.float64),
        atol=2 * voxel,
        rtol=0,
    )
    assert abs(mesh.volume - 0.3 * 0.5 * 0.2) < 0.15 * 0.3 * 0.5 * 0.2  # positive: outward normals
    torch.testing.assert_close(
        torch.tensor(mesh.bounds.mean(0)), torch.zeros(3, dtype=torch.float64), atol=voxel, rtol=0
    )


def test_one_view_cannot_carve_what_it_does_not_see():
    views = box_views()
    front = {k: v[:1] for k, v in views.items()}  # the +x view only
    occupancy = carve_occupancy(
        front["depth"], front["mask"], front["intrinsics"], front["cam_to_obj"], 32
    )
    # behind the visible face (x = +0.15) everything along those rays stays occupied, in front of it
    # nothing
    axis = (torch.arange(32) + 0.5) / 32 * 1.1 - 0.55
    centre_y, centre_z = 16, 16
    column = occupancy[:, centre_y, centre_z]
    assert column[axis < 0.1].all() and not column[axis > 0.2].any()


def test_no_surface_gives_an_empty_mesh():
    empty = torch.zeros(6, 16, 16)
    views = box_views(16)
    occupancy = carve_occupancy(empty, empty.bool(), views["intrinsics"], views["cam_to_obj"], 16)
    assert not occupancy.any() and len(occupancy_mesh(occupancy).faces) == 0


def test_a_deepddf_shape_is_meshed_in_the_canonical_frame():
    torch.manual_seed(0)
    mesh = shape_mesh(
        DeepDDF(TINY_DEEPDDF).eval(),
        torch.randn(TINY_DEEPDDF.latent_dim) * 0.1,
        image_size=24,
        resolution=24,
    )
    assert len(mesh.faces) == 0 or (abs(mesh.vertices) <= 0.55 + 1e-6).all()
