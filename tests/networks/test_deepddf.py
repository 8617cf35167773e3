import math
from dataclasses import replace

import pytest
import torch

from geometry.cameras import intrinsics_from_fov, look_at, pixel_rays
from geometry.sphere import ray_sphere_intersection
from geometry.transforms import sim3_matrix
from networks.deepddf import DeepDDF
from networks.deepddf_config import DeepDDFConfig
from networks.deepddf_rendering import (
    NORMAL_OFFSET_RADIANS,
    neighbour_directions,
    normals_from_neighbours,
    query_camera_rays,
    query_entering_rays,
    render_depth,
    sphere_crossings,
)

TINY = DeepDDFConfig(
    latent_dim=16,
    decoder_fc_dim=64,
    num_upsamplings=3,
    samples_per_ray=8,
    first_dim=26,
    hidden_dim=32,
    num_layers=6,
    skip_layer=4,
)


def linear(fan_in, fan_out):
    return fan_in * fan_out + fan_out


def test_default_network_matches_the_papers_description():
    model = DeepDDF()
    # f_d: FC 256 -> 512, then ConvTranspose3d(k=4) 512 -> 256 -> 128 -> 64 -> 32
    decoder = linear(256, 512) + sum(c * (c // 2) * 4**3 + c // 2 for c in (512, 256, 128, 64))
    # f_mlp: 32 samples x 32 channels = 1024 -> 250; (250 + 6) -> 512; 4 x 512 -> 512; layer 7 sees
    # 512 + 256; 4 x 512 -> 512; 512 -> 1: twelve FC layers
    mlp = (
        linear(1024, 250)
        + linear(256, 512)
        + 4 * linear(512, 512)
        + linear(512 + 256, 512)
        + 4 * linear(512, 512)
        + linear(512, 1)
    )
    assert sum(p.numel() for p in model.decoder.parameters()) == decoder
    assert sum(p.numel() for p in model.mlp.parameters()) == mlp
    assert len(model.mlp.layers) == 12
    latent = torch.zeros(2, 256)
    assert model.voxel_grid(latent).shape == (2, 32, 16, 16, 16)
    entry = torch.nn.functional.normalize(torch.randn(2, 5, 3), dim=-1)
    assert model.ray_features(model.voxel_grid(latent), entry, -entry).shape == (2, 5, 1024)
    torch.testing.assert_close(
        model.sample_distances[[0, -1]], torch.tensor([1 - math.sqrt(3) / 2, 1 + math.sqrt(3) / 2])
    )


def test_trilinear_features_match_a_hand_interpolation():
    torch.manual_seed(0)
    model = DeepDDF(TINY)
    grid = torch.randn(1, model.decoder.channels, 8, 8, 8)
    entry = torch.tensor([[[0.0, 0.0, -1.0]]])
    direction = torch.tensor([[[0.1, 0.05, 1.0]]])
    direction = direction / direction.norm()
    features = model.ray_features(grid, entry, direction).reshape(8, -1)  # (S, C)
    for sample, distance in enumerate(model.sample_distances):
        point = entry[0, 0] + distance * direction[0, 0]
        if (point.abs() > 0.5).any():
            assert (features[sample] == 0).all()  # outside the grid's cube: zero features
            continue
        index = (point / 0.5 + 1) / 2 * 7  # align_corners=True: -0.5 -> 0, 0.5 -> G - 1
        low = index.floor().long().clamp(max=6)
        weight = index - low
        expected = torch.zeros(grid.shape[1])
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    w = (
                        (weight[0] if dx else 1 - weight[0])
                        * (weight[1] if dy else 1 - weight[1])
                        * (weight[2] if dz else 1 - weight[2])
                    )
                    # (D, H, W) = (z, y, x)
                    expected += w * grid[0, :, low[2] + dz, low[1] + dy, low[0] + dx]
        torch.testing.assert_close(features[sample], expected, atol=1e-5, rtol=1e-5)
    assert (features == 0).any() and (features != 0).any()


def camera_setup(distance):
    K = intrinsics_from_fov(50.0, 12, 12)[None]
    pose = look_at(torch.tensor([[0.3, 0.4, -distance]]), torch.zeros(1, 3))
    directions, _ = pixel_rays(K, 12, 12)
    return K, pose, directions.reshape(1, -1, 3)


def test_depth_outside_the_sphere_is_sphere_distance_plus_entry_depth():
    torch.manual_seed(1)
    # hits: before the sphere exit
    model = DeepDDF(replace(TINY, hit_threshold=0.0, surface_radius=1.0))
    latent = torch.randn(1, 16)
    _, pose, directions = camera_setup(2.5)
    result = query_camera_rays(model, latent, pose, directions)
    object_dirs = directions @ pose[0, :3, :3].T
    origins = pose[:, None, :3, 3].expand_as(object_dirs)
    t_near, t_far, on_sphere = ray_sphere_intersection(origins, object_dirs)
    entry = origins + t_near[..., None] * object_dirs
    from_entry = 1.0 / model(latent, entry, object_dirs)
    inside = on_sphere & (from_entry <= t_far - t_near)
    assert inside.any() and (~on_sphere).any()
    assert torch.equal(result.hit, inside)
    torch.testing.assert_close(result.distance[inside], (t_near + from_entry)[inside])
    assert (result.distance[~inside] == 0).all()
    assert (result.inverse[~on_sphere] == 0).all()
    # a camera moved forward along each ray to its entry point sees the same surface point
    for ray in torch.nonzero(inside[0])[:5, 0]:
        at_entry = pose.clone()
        at_entry[0, :3, 3] = entry[0, ray]
        moved = query_camera_rays(model, latent, at_entry, directions[:, ray : ray + 1])
        torch.testing.assert_close(moved.distance[0, 0] + t_near[0, ray], result.distance[0, ray])


class ConstantDDF(DeepDDF):
    """A stand-in that puts the surface at ``distance`` from every entry point, whatever the
    latent."""

    def __init__(self, config, distance=1.5):
        super().__init__(config)
        self.distance = distance

    def forward(self, latent, entry, direction, grid=None):
        return torch.full(entry.shape[:-1], 1.0 / self.distance)


def test_a_surface_predicted_beyond_the_sphere_exit_is_no_hit():
    model = ConstantDDF(replace(TINY, use_voxel_grid=False, hit_threshold=0.0, surface_radius=1.0))
    _, pose, directions = camera_setup(2.5)
    result = query_camera_rays(model, torch.zeros(1, 16), pose, directions)
    object_dirs = directions @ pose[0, :3, :3].T
    origins = pose[:, None, :3, 3].expand_as(object_dirs)
    t_near, t_far, on_sphere = ray_sphere_intersection(origins, object_dirs)
    chord = t_far - t_near  # 2 through the centre, shorter towards the sphere's silhouette
    inside = on_sphere & (chord >= model.distance)
    assert inside.any() and (on_sphere & ~inside).any()
    assert torch.equal(result.hit, inside)
    torch.testing.assert_close(result.distance[inside], t_near[inside] + model.distance)
    assert (result.distance[~inside] == 0).all()


@pytest.mark.parametrize("radius", [0.55, 0.8])
def test_a_surface_point_outside_the_surface_radius_is_no_hit(radius):
    """Rays at impact parameter b from the centre (closest approach) put the constant-distance
    surface at radius² = b² + (d − √(1 − b²))² from the centre (entry at √(1 − b²) before the
    closest point)."""
    model = ConstantDDF(
        replace(TINY, use_voxel_grid=False, hit_threshold=0.0, surface_radius=radius), distance=0.9
    )
    pose = look_at(torch.tensor([[0.0, 0.0, -3.0]]), torch.zeros(1, 3))
    directions = torch.nn.functional.normalize(
        torch.stack([torch.linspace(-0.32, 0.32, 41), torch.zeros(41), torch.ones(41)], dim=-1),
        dim=-1,
    )[None]
    result = query_camera_rays(model, torch.zeros(1, 16), pose, directions)
    # b = 3 sin(angle to the axis)
    impact = 3.0 * torch.linalg.vector_norm(directions[0, :, :2], dim=-1)
    half_chord = (1.0 - impact.square()).clamp_min(0).sqrt()
    surface_radius = (impact.square() + (0.9 - half_chord).square()).sqrt()
    expected = (impact < 1.0) & (surface_radius <= radius)
    assert expected.any() and ((impact < 1.0) & ~expected).any()
    assert torch.equal(result.hit[0], expected)


def test_only_rays_entering_the_sphere_are_queried_with_the_same_values_and_gradients():
    torch.manual_seed(2)
    model = DeepDDF(TINY)
    latent = torch.randn(2, 16, requires_grad=True)
    poses, directions = [], []
    for distance in (2.5, 6.0):  # different numbers of entering rays per image
        _, pose, rays = camera_setup(distance)
        poses.append(pose)
        directions.append(rays)
    pose, directions = torch.cat(poses), torch.cat(directions)
    object_dirs = directions @ pose[:, :3, :3].transpose(1, 2)
    origins = pose[:, None, :3, 3].expand_as(object_dirs)
    t_near, _, on_sphere = ray_sphere_intersection(origins, object_dirs)
    entry = origins + t_near[..., None] * object_dirs
    counts = on_sphere.sum(1)
    assert counts[1] < counts[0] < on_sphere.shape[1]
    queried = []
    handle = model.mlp.register_forward_hook(
        lambda module, args, output: queried.append(output.shape[1])
    )
    culled = query_entering_rays(model, latent, entry, object_dirs, on_sphere)
    handle.remove()
    assert queried == [int(counts[0])]  # the model ran on the largest image's entering rays only
    reference = model(latent, entry, object_dirs)  # every ray
    torch.testing.assert_close(culled[on_sphere], reference[on_sphere])
    assert (culled[~on_sphere] == 0).all()
    weights = torch.rand_like(reference)
    (grad_culled,) = torch.autograd.grad((culled * weights * on_sphere).sum(), latent)
    (grad_reference,) = torch.autograd.grad((reference * weights * on_sphere).sum(), latent)
    torch.testing.assert_close(grad_culled, grad_reference)


def test_cpu_inference_packs_the_entering_rays_of_all_images_into_one_query():
    """Without gradients on the CPU the model runs once on exactly the entering rays of all images
    (no padding to the largest image's count), with the values of a call on every ray; packed
    sampling needs the table lookup."""
    torch.manual_seed(2)
    model = DeepDDF(TINY)
    latent = torch.randn(2, 16)
    poses, directions = [], []
    for distance in (2.5, 6.0):
        _, pose, rays = camera_setup(distance)
        poses.append(pose)
        directions.append(rays)
    pose, directions = torch.cat(poses), torch.cat(directions)
    rays = sphere_crossings(pose, directions)
    queried = []
    handle = model.mlp.register_forward_hook(
        lambda module, args, output: queried.append(output.numel())
    )
    with torch.no_grad():
        packed = query_entering_rays(model, latent, rays.entry, rays.directions, rays.on_sphere)
        reference = model(latent, rays.entry, rays.directions)
    handle.remove()
    assert queried[0] == int(rays.on_sphere.sum()) < 2 * int(rays.on_sphere.sum(1).max())
    torch.testing.assert_close(
        packed[rays.on_sphere], reference[rays.on_sphere], atol=1e-6, rtol=1e-5
    )
    assert (packed[~rays.on_sphere] == 0).all()
    grid = model.voxel_grid(latent)
    with pytest.raises(
        RuntimeError, match="packed rays are sampled on the CPU without gradients only"
    ):
        model.ray_features(
            grid,
            rays.entry[:1],
            rays.directions[:1],
            torch.zeros(1, rays.entry.shape[1], dtype=torch.long),
        )


def test_scaling_the_object_scales_the_distances():
    torch.manual_seed(2)
    model = DeepDDF(replace(TINY, hit_threshold=0.0))
    latent = torch.randn(1, 16)
    _, pose, directions = camera_setup(2.0)
    # world = camera frame here; object pose in the world: x_world = 2 x_obj (uniform scale 2)
    obj_to_world = sim3_matrix(torch.eye(3)[None], torch.full((1, 3), 2.0), torch.zeros(1, 3))
    scaled_pose = pose.clone()
    scaled_pose[:, :3, 3] *= (
        2.0  # camera twice as far in the world: same view of the doubled object
    )
    cam_to_obj = torch.linalg.inv(obj_to_world) @ scaled_pose
    plain = query_camera_rays(model, latent, pose, directions)
    scaled = query_camera_rays(model, latent, cam_to_obj, directions)
    torch.testing.assert_close(scaled.distance, 2.0 * plain.distance)
    torch.testing.assert_close(scaled.inverse, plain.inverse / 2.0)


def two_views():
    """A seeded tiny DeepDDF, two latents and two 12² views 1.5 units from it: (model, latent, K,
    pose, directions)."""
    torch.manual_seed(3)
    model = DeepDDF(TINY)
    latent = torch.randn(2, 16)
    K, pose, directions = camera_setup(1.5)
    return model, latent, K.expand(2, 3, 3), pose.expand(2, 4, 4), directions


def test_render_depth_is_z_depth_and_chunking_does_not_change_it():
    model, latent, K, pose, directions = two_views()
    whole = render_depth(model, latent, K, pose, 12, 12)
    chunked = render_depth(model, latent, K, pose, 12, 12, chunk_rays=7)
    torch.testing.assert_close(whole.depth, chunked.depth)
    rays = query_camera_rays(model, latent, pose, directions.expand(2, -1, -1))
    torch.testing.assert_close(whole.depth.reshape(2, -1), rays.distance * directions[..., 2])
    assert torch.equal(whole.mask, whole.depth > 0)


def test_render_depth_in_a_region_equals_the_full_rendering_there_and_skips_the_rest():
    model, latent, K, pose, _ = two_views()
    region = torch.zeros(2, 12, 12, dtype=torch.bool)
    region[0, 2:9, 3:7] = True
    region[1, 5:12, 0:12] = True
    queried = []
    handle = model.mlp.register_forward_hook(
        lambda module, args, output: queried.append(output.shape[1])
    )
    whole = render_depth(model, latent, K, pose, 12, 12)
    for chunk_rays in (16384, 7):
        queried.clear()
        part = render_depth(model, latent, K, pose, 12, 12, chunk_rays=chunk_rays, region=region)
        for name in ("depth", "inverse_distance", "mask"):
            inside, outside = getattr(part, name)[region], getattr(part, name)[~region]
            assert torch.equal(inside, getattr(whole, name)[region]), name
            assert not outside.any(), name
        if chunk_rays > 144:  # one call, on at most the largest region's rays instead of all 144
            assert len(queried) == 1 and queried[0] <= int(region.flatten(1).sum(1).max()) < 144
    handle.remove()
    # the region cuts through the object
    assert whole.mask[region].any() and whole.mask[~region].any()


def test_neighbour_directions_turn_right_and_down_by_the_offset():
    directions = torch.randn(50, 3, dtype=torch.float64) * 0.2 + torch.tensor(
        [0, 0, 1.0], dtype=torch.float64
    )
    directions = torch.nn.functional.normalize(directions, dim=-1)
    right, down = neighbour_directions(directions)
    for turned in (right, down):
        torch.testing.assert_close(turned.norm(dim=-1), torch.ones(50, dtype=torch.float64))
        angle = torch.acos((turned * directions).sum(-1).clamp(max=1.0))
        # a rotation by ε about the camera y (x) axis turns a ray by ε times the sine of its angle
        # to that axis
        assert (
            angle.max() <= NORMAL_OFFSET_RADIANS * (1 + 1e-9)
            and angle.min() > 0.8 * NORMAL_OFFSET_RADIANS
        )
    assert (right[:, 0] > directions[:, 0]).all() and (down[:, 1] > directions[:, 1]).all()


class PlaneDDF(DeepDDF):
    """A stand-in with a closed form: the plane z_obj = 0.2, whatever the latent (for normals)."""

    def forward(self, latent, entry, direction, grid=None):
        t = (0.2 - entry[..., 2]) / direction[..., 2]
        return torch.where(t > 0, 1.0 / t, torch.zeros_like(t))


def test_normals_from_neighbours_recover_a_plane():
    model = PlaneDDF(replace(TINY, use_voxel_grid=False, hit_threshold=0.0, surface_radius=1.0))
    _, pose, directions = camera_setup(1.2)
    normals, valid = normals_from_neighbours(model, torch.zeros(1, 16), pose, directions)
    assert valid.sum() > 50
    # the plane's normal facing a camera at z < 0
    expected = pose[0, :3, :3].T @ torch.tensor([0.0, 0.0, -1.0])
    angle = torch.rad2deg(torch.acos((normals[valid] @ expected).clamp(max=1.0)))
    assert angle.max() < 0.5
    assert (normals[~valid] == 0).all()


class RoundingPlaneDDF(PlaneDDF):
    """The plane, its output rounded to bf16 whenever autocast is on (what a bf16 network's last
    layer does)."""

    def forward(self, latent, entry, direction, grid=None):
        value = super().forward(latent, entry, direction, grid)
        return (
            value.to(torch.bfloat16).to(value.dtype) if torch.is_autocast_enabled("cpu") else value
        )


def test_normals_under_bf16_autocast_are_computed_in_fp32():
    model = RoundingPlaneDDF(
        replace(TINY, use_voxel_grid=False, hit_threshold=0.0, surface_radius=1.0)
    )
    _, pose, directions = camera_setup(1.2)
    latent = torch.zeros(1, 16)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        rounded = query_camera_rays(model, latent, pose, directions).inverse
        normals, valid = normals_from_neighbours(model, latent, pose, directions)
    assert (
        rounded != query_camera_rays(model, latent, pose, directions).inverse
    ).any()  # the stand-in rounds
    expected = pose[0, :3, :3].T @ torch.tensor([0.0, 0.0, -1.0])
    assert (
        valid.sum() > 50
        and torch.rad2deg(torch.acos((normals[valid] @ expected).clamp(max=1.0))).max() < 0.5
    )
    network = DeepDDF(TINY).eval()  # a real network: the same normals as without autocast
    latent = 0.1 * torch.randn(1, TINY.latent_dim, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        reference = normals_from_neighbours(network, latent, pose, directions)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            grid = network.voxel_grid(latent)  # computed under autocast, as in bf16-mixed training
            centre = query_camera_rays(network, latent, pose, directions, grid)
            mixed = normals_from_neighbours(network, latent, pose, directions, grid, centre=centre)
    assert mixed[0].dtype == torch.float32 and torch.equal(mixed[1], reference[1])
    torch.testing.assert_close(mixed[0], reference[0])


def test_ablation_without_voxel_grid_builds_no_decoder():
    model = DeepDDF(replace(TINY, use_voxel_grid=False))
    assert model.decoder is None and not any(
        n.startswith("decoder") for n, _ in model.named_parameters()
    )
    entry = torch.nn.functional.normalize(torch.randn(3, 4, 3), dim=-1)
    assert model(torch.randn(3, 16), entry, -entry).shape == (3, 4)
    with pytest.raises(RuntimeError, match="use_voxel_grid"):
        model.voxel_grid(torch.zeros(1, 16))
    with pytest.raises(ValueError, match="skip_layer"):
        DeepDDF(DeepDDFConfig(num_layers=6, skip_layer=7))
