"""The sphere tracer against closed forms: spheres, an ellipsoid, boxes, and a procedural chair's
exact SDF against its mesh rendered by pyrender. Rays are built here from ``K`` directly (not with
geometry.cameras.pixel_rays), so an error in the tracer's pixel rays or frames shows as depth or
mask errors."""

from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.ndimage import binary_erosion, maximum_filter, minimum_filter

from estimation.shape_inference import sphere_cameras
from estimation.sphere_tracing import trace_depth
from estimation.sphere_tracing_settings import DIST_LEVEL_STEPS, TracingSettings
from geometry.cameras import intrinsics_from_fov, look_at
from geometry.rotations import random_rotations
from geometry.sphere import ray_sphere_intersection
from geometry.transforms import invert_affine, sim3_matrix
from shapes.furniture import generate
from shapes.primitive_sdf import union_sdf
from shapes.primitives import DEFAULT_SECTIONS
from shapes.rendering import DepthNormalRenderer

DEFAULT = TracingSettings()
TAU = DEFAULT.threshold


def camera(eye, target=(0.0, 0.0, 0.0), height=32, width=32, fov=60.0):
    """``(K (3, 3), cam_to_obj (4, 4))`` in float64, the camera at ``eye`` looking at ``target``."""
    pose = look_at(
        torch.tensor(eye, dtype=torch.float64), torch.tensor(target, dtype=torch.float64)
    )
    return intrinsics_from_fov(fov, height, width, dtype=torch.float64), pose


def object_rays(K, pose, height, width):
    """Object-frame unit rays (H, W, 3), their camera z components (H, W) and camera-frame rays (H,
    W, 3)."""
    v, u = torch.meshgrid(
        torch.arange(height, dtype=torch.float64),
        torch.arange(width, dtype=torch.float64),
        indexing="ij",
    )
    rays = torch.stack(
        [(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], torch.ones_like(u)], dim=-1
    )
    rays = rays / rays.norm(dim=-1, keepdim=True)
    return rays @ pose[:3, :3].T, rays[..., 2], rays


def interior(mask):
    """Pixels whose 3 × 3 neighbourhood agrees with them: silhouette pixels are excepted."""
    mask = np.asarray(mask)
    return binary_erosion(mask, np.ones((3, 3))) | binary_erosion(
        ~mask, np.ones((3, 3)), border_value=1
    )


def angle_degrees(a, b):
    return torch.rad2deg(torch.arccos(((a * b).sum(-1)).clamp(-1.0, 1.0)))


def sphere_sdf(radius):
    return lambda p: p.norm(dim=-1) - radius


def sphere_closed_form(K, pose, height, width, radius):
    """Hit mask, z-depth, camera-frame normals and cos(incidence) of the sphere |x| = radius."""
    dirs, z_per_distance, camera_dirs = object_rays(K, pose, height, width)
    t_near, _, hit = ray_sphere_intersection(pose[:3, 3].expand_as(dirs), dirs, radius)
    normal = (pose[:3, 3] + t_near[..., None] * dirs) / radius
    cos = -(normal * dirs).sum(-1)
    return hit, torch.where(hit, t_near * z_per_distance, 0.0), normal @ pose[:3, :3], cos


def box_sdf(rotation, half, centre):
    """Exact SDF of the box ``rotation · [-half, half] + centre``."""

    def sdf(p):
        q = ((p - centre) @ rotation).abs() - half
        return q.clamp_min(0.0).norm(dim=-1) + q.max(dim=-1).values.clamp_max(0.0)

    return sdf


def slab_closed_form(K, pose, height, width, rotation, half, centre):
    """Slab-method hits of the box: mask, z-depth, camera-frame normals, cos(incidence), face
    ids."""
    dirs, z_per_distance, _ = object_rays(K, pose, height, width)
    local_dirs, origin = dirs @ rotation, (pose[:3, 3] - centre) @ rotation
    t0, t1 = (-half - origin) / local_dirs, (half - origin) / local_dirs
    t_enter, axis = torch.minimum(t0, t1).max(dim=-1)
    t_exit = torch.maximum(t0, t1).min(dim=-1).values
    hit = (t_enter < t_exit) & (t_enter > 0)
    sign = -torch.sign(local_dirs.gather(-1, axis[..., None]))[..., 0]
    local_normal = torch.nn.functional.one_hot(axis, 3).to(dirs) * sign[..., None]
    normal = local_normal @ rotation.T
    face = torch.where(hit, 2 * axis + (sign > 0).long() + 1, 0)
    return (
        hit,
        torch.where(hit, t_enter * z_per_distance, 0.0),
        normal @ pose[:3, :3],
        -(normal * dirs).sum(-1),
        face,
    )


SPHERE_VIEWS = {
    "camera on the unit sphere": dict(
        eye=tuple(np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])), radius=0.35
    ),
    "off-centre target, 24 x 32": dict(
        eye=(0.8, -0.5, 0.6), target=(0.08, 0.1, 0.0), radius=0.4, height=24
    ),
}


@pytest.mark.parametrize("view", SPHERE_VIEWS.values(), ids=SPHERE_VIEWS.keys())
def test_sphere_depth_mask_and_normals_match_the_closed_form(view):
    height, radius = view.get("height", 32), view["radius"]
    K, pose = camera(view["eye"], view.get("target", (0.0, 0.0, 0.0)), height=height)
    traced = trace_depth(sphere_sdf(radius), K, pose, height, 32)
    hit, depth, normals, cos = sphere_closed_form(K, pose, height, 32, radius)
    keep = torch.from_numpy(interior(hit))
    assert torch.equal(traced.mask[keep], hit[keep])
    inside = keep & hit
    assert inside.sum() > 100
    # converged where |sdf| < τ: the distance along the ray is within τ / cos(incidence) of the
    # surface
    assert ((traced.depth - depth).abs()[inside] <= TAU / cos[inside]).all()
    assert angle_degrees(traced.normals, normals)[inside].max() < 0.01
    assert (traced.depth[~traced.mask] == 0).all() and (traced.normals[~traced.mask] == 0).all()


def test_camera_inside_the_bounding_sphere_sees_only_what_lies_ahead():
    """|eye| = 0.27 < 0.5: rays start at the camera, not at the sphere entry behind it, where a
    second ball lies."""
    K, pose = camera((0.0, 0.1, -0.25))
    # 0.1 behind the camera, within the bounding sphere with its radius
    behind = pose[:3, 3] - 0.1 * pose[:3, 2]

    def two_balls(p):
        return torch.minimum(p.norm(dim=-1) - 0.12, (p - behind).norm(dim=-1) - 0.04)

    traced = trace_depth(two_balls, K, pose, 32, 32)
    hit, depth, _, cos = sphere_closed_form(K, pose, 32, 32, 0.12)
    keep = torch.from_numpy(interior(hit))
    assert torch.equal(traced.mask[keep], hit[keep])
    inside = keep & hit
    assert inside.sum() > 100 and (traced.depth >= 0).all()
    assert ((traced.depth - depth).abs()[inside] <= TAU / cos[inside]).all()


def test_anisotropic_object_pose_traces_the_ellipsoid():
    """cam_to_obj with scale: the unit-frame sphere is an ellipsoid in the camera frame, distances
    convert per ray."""
    rotation = random_rotations(1, torch.Generator().manual_seed(3), dtype=torch.float64)[0]
    obj_to_world = sim3_matrix(
        rotation,
        torch.tensor([0.8, 1.3, 1.0], dtype=torch.float64),
        torch.tensor([0.05, -0.04, 0.1], dtype=torch.float64),
    )
    K, cam_to_world = camera((0.6, 0.7, -1.1), target=(0.05, -0.04, 0.1))
    cam_to_obj = invert_affine(obj_to_world) @ cam_to_world
    traced = trace_depth(sphere_sdf(0.3), K, cam_to_obj, 32, 32)
    # closed form in the camera frame: points x with |A x + p| = 0.3, A the linear part of
    # cam_to_obj
    _, _, camera_dirs = object_rays(K, torch.eye(4, dtype=torch.float64), 32, 32)
    linear, offset = cam_to_obj[:3, :3], cam_to_obj[:3, 3]
    mapped = camera_dirs @ linear.T
    a, b, c = (mapped * mapped).sum(-1), (mapped * offset).sum(-1), offset @ offset - 0.3**2
    hit = b * b - a * c > 0
    t = (-b - (b * b - a * c).clamp_min(0.0).sqrt()) / a
    depth = torch.where(hit, t * camera_dirs[..., 2], 0.0)
    keep = torch.from_numpy(interior(hit))
    assert torch.equal(traced.mask[keep], hit[keep])
    inside = keep & hit
    assert inside.sum() > 40
    assert (traced.depth - depth).abs()[
        inside
    ].max() < 2e-4  # τ / cos α in the object frame, rescaled ≤ 1.3×
    point = offset + t[..., None] * mapped  # object frame: the normal is the point / radius
    normal = point @ linear  # A^T ∇sdf
    normal = normal / normal.norm(dim=-1, keepdim=True)
    assert angle_degrees(traced.normals, normal)[inside].max() < 0.05


BOX = dict(
    rotation=random_rotations(1, torch.Generator().manual_seed(7), dtype=torch.float64)[0],
    half=torch.tensor([0.22, 0.12, 0.3], dtype=torch.float64),
    centre=torch.tensor([0.03, -0.02, 0.05], dtype=torch.float64),
)


@pytest.mark.parametrize("normals", ["autograd", "central"])
def test_box_depth_and_normals_match_the_slab_intersection(normals):
    # sees three faces
    corner = BOX["rotation"] @ torch.tensor([0.5, 0.6, -0.62], dtype=torch.float64)
    K, pose = camera((corner / corner.norm()).tolist())
    traced = trace_depth(box_sdf(**BOX), K, pose, 32, 32, TracingSettings(normals=normals))
    hit, depth, normal, cos, face = slab_closed_form(K, pose, 32, 32, **BOX)
    same_face = torch.from_numpy(
        maximum_filter(face.numpy(), size=3) == minimum_filter(face.numpy(), size=3)
    )
    inside = same_face & hit
    assert inside.sum() > 60 and len(face[inside].unique()) == 3  # three faces seen away from edges
    assert torch.equal(traced.mask[same_face], hit[same_face])
    assert ((traced.depth - depth).abs()[inside] <= TAU / cos[inside]).all()
    assert angle_degrees(traced.normals, normal)[inside].max() < 0.01


# where it is meant to help: grazing rays, and a far field below the true distance
OVER_RELAXATION_SCENES = {
    "slab seen at grazing angles": (
        box_sdf(
            torch.eye(3, dtype=torch.float64),
            torch.tensor([0.3, 0.02, 0.3], dtype=torch.float64),
            torch.zeros(3, dtype=torch.float64),
        ),
        (0.0, 0.25, -1.0),
    ),
    "box clamped at 0.05 like a DeepSDF": (
        lambda p: box_sdf(**BOX)(p).clamp_max(0.05),
        (0.55, 0.45, -0.7),
    ),
}


@pytest.mark.parametrize(
    "scene", OVER_RELAXATION_SCENES.values(), ids=OVER_RELAXATION_SCENES.keys()
)
def test_over_relaxation_reaches_the_same_depths_with_fewer_evaluations(scene):
    sdf, eye = scene
    K, pose = camera(eye)
    plain, relaxed = (
        trace_depth(sdf, K, pose, 32, 32, TracingSettings(levels=(1,), omega=omega))
        for omega in (1.0, 1.5)
    )
    assert torch.equal(relaxed.mask, plain.mask) and relaxed.mask.sum() > 60
    assert (relaxed.depth - plain.depth).abs().max() < 1e-3  # each within τ / cos α of the surface
    assert relaxed.sdf_points < 0.95 * plain.sdf_points


def test_max_step_keeps_an_extrapolating_field_from_tunnelling_through_a_thin_plate():
    """Exact within 0.05 of the plate, 3× too large beyond (as a learned SDF beyond its training
    clamp)."""
    plate = box_sdf(
        torch.eye(3, dtype=torch.float64),
        torch.tensor([0.3, 0.01, 0.3], dtype=torch.float64),
        torch.zeros(3, dtype=torch.float64),
    )

    def extrapolating(p):
        d = plate(p)
        return torch.where(d.abs() < 0.05, d, d.sign() * (0.05 + 3.0 * (d.abs() - 0.05)))

    K, pose = camera((0.2, 0.9, -0.4))
    exact = trace_depth(plate, K, pose, 32, 32)
    assert exact.mask.sum() > 200
    assert trace_depth(extrapolating, K, pose, 32, 32).mask.sum() < exact.mask.sum() / 2
    clamped = trace_depth(extrapolating, K, pose, 32, 32, TracingSettings(max_step=0.05))
    assert torch.equal(clamped.mask, exact.mask)
    assert (clamped.depth - exact.depth).abs().max() < 1e-3


def chair_sdf(chair):
    return lambda p: torch.from_numpy(union_sdf(chair.primitives, p.detach().double().numpy()))


CHAIR_VIEWS = [
    (0.6, 0.5, -0.9),
    (0.2, -0.6, -0.7),
]  # front-right from above; from below (legs: cylinders)


@pytest.mark.parametrize(
    "direction", [(-0.8, 0.3, 0.5), CHAIR_VIEWS[1]]
)  # the first: a rail 2 pixels high
def test_coarse_to_fine_equals_single_level_tracing(direction):
    chair = generate("chair", 3)
    K, poses = sphere_cameras(48, directions=torch.tensor([direction], dtype=torch.float64))
    settings = TracingSettings(normals="central")
    fine, single = (
        trace_depth(chair_sdf(chair), K, poses[0], 48, 48, s)
        for s in (settings, replace(settings, levels=(1,)))
    )
    assert torch.equal(fine.mask, single.mask) and fine.mask.sum() > 300
    assert (fine.depth - single.depth).abs().max() < 1e-3  # both within τ / cos α of the surface
    sphere = trace_depth(sphere_sdf(0.4), K, poses[0], 48, 48)
    sphere_single = trace_depth(sphere_sdf(0.4), K, poses[0], 48, 48, TracingSettings(levels=(1,)))
    assert torch.equal(sphere.mask, sphere_single.mask)


def naive_dist_schedule_evaluations(sdf, K, pose, size, radius, level_steps):
    """SDF evaluations of plain sphere tracing (ω = 1) with DIST's schedule on levels (2, 1), one
    ray at a time: each coarse ray (2 × 2 block centres) marches ``level_steps[0]`` steps from its
    sphere entry, each full- resolution ray then starts where its block's ray stopped (at least at
    its own entry)."""

    def ray(u, v):
        direction = torch.stack(
            [(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], torch.ones_like(u)]
        )
        direction = pose[:3, :3] @ (direction / direction.norm())
        return direction / direction.norm()

    def march(direction, start, steps):
        t_near, t_far, crosses = ray_sphere_intersection(pose[:3, 3], direction, radius)
        t, count = max(float(start), float(t_near.clamp_min(0.0))), 0
        if not crosses or t >= t_far:
            return 0.0 if not crosses else t, 0
        for _ in range(steps):
            d, count = float(sdf(pose[:3, 3] + t * direction)), count + 1
            if abs(d) < TAU:
                break
            t += d
            if t > t_far or t < t_near.clamp_min(0.0):
                break
        return t, count

    total, reached = 0, {}
    for i in range(size // 2):
        for j in range(size // 2):
            reached[i, j], count = march(
                ray(torch.tensor(2.0 * j + 0.5), torch.tensor(2.0 * i + 0.5)), 0.0, level_steps[0]
            )
            total += count
    for i in range(size):
        for j in range(size):
            total += march(
                ray(torch.tensor(float(j)), torch.tensor(float(i))),
                reached[i // 2, j // 2],
                level_steps[1],
            )[1]
    return total


def test_dist_schedule_starts_each_ray_where_its_coarse_pixel_stopped():
    K, pose = camera((0.3, 0.5, 0.8), height=12, width=12)
    sdf = sphere_sdf(0.3)
    settings = TracingSettings(
        levels=(2, 1), level_steps=(2, 50), omega=1.0, grad_steps=0, normals="none"
    )
    traced = trace_depth(sdf, K, pose, 12, 12, settings)
    assert traced.sdf_points == naive_dist_schedule_evaluations(
        sdf, K, pose, 12, DEFAULT.radius, (2, 50)
    )
    assert traced.steps <= 52


def test_dist_schedule_traces_the_sphere_with_fewer_evaluations():
    K, pose = camera((0.3, 0.5, 0.8), height=32, width=32)
    hit, depth, _, cos = sphere_closed_form(K, pose, 32, 32, 0.35)
    exact = trace_depth(sphere_sdf(0.35), K, pose, 32, 32, TracingSettings(normals="none"))
    dist = trace_depth(
        sphere_sdf(0.35),
        K,
        pose,
        32,
        32,
        TracingSettings(level_steps=DIST_LEVEL_STEPS, normals="none"),
    )
    keep = torch.from_numpy(interior(hit))
    assert torch.equal(dist.mask[keep], hit[keep]) and (keep & hit).sum() > 100
    assert ((dist.depth - depth).abs()[keep & hit] <= TAU / cos[keep & hit]).all()
    assert dist.steps <= sum(DIST_LEVEL_STEPS) and dist.sdf_points < exact.sdf_points


def test_pruning_changes_the_cost_only():
    chair = generate("chair", 3)
    K, poses = sphere_cameras(32, directions=torch.tensor([CHAIR_VIEWS[0]], dtype=torch.float64))
    settings = TracingSettings(normals="central")
    pruned, full = (
        trace_depth(chair_sdf(chair), K, poses[0], 32, 32, replace(settings, prune=prune))
        for prune in (True, False)
    )
    assert torch.equal(pruned.depth, full.depth) and torch.equal(pruned.mask, full.mask)
    assert pruned.steps == full.steps and pruned.sdf_points < full.sdf_points / 2


def test_chunking_bounds_the_points_per_call_and_changes_nothing_else():
    K, pose = camera((0.3, 0.5, 0.8), height=24, width=24)
    sizes = []

    def recorded(points):
        sizes.append(len(points))
        return sphere_sdf(0.35)(points)

    whole = trace_depth(recorded, K, pose, 24, 24)
    largest = max(sizes)
    sizes.clear()
    chunked = trace_depth(recorded, K, pose, 24, 24, TracingSettings(chunk_points=100))
    assert largest > 300 and max(sizes) == 100
    assert torch.equal(chunked.mask, whole.mask) and torch.equal(chunked.depth, whole.depth)
    assert (
        torch.allclose(chunked.normals, whole.normals, atol=1e-12)
        and chunked.sdf_points == whole.sdf_points
    )


def test_chair_matches_its_mesh_rendered_by_pyrender():
    """The exact SDF of the primitives against pyrender's depth and face normals of their mesh.

    Tolerance: the tracer stops within τ of the surface, i.e. τ / cos α along the ray; the mesh's
    cylinders are ``DEFAULT_SECTIONS``-gon prisms inscribed in the true ones, up to ``r (1 − cos(π /
    n))`` inside (2.9e-5 for the legs' r = 0.0137) and with face normals up to π / n off; the 24-bit
    depth buffer adds ≤ 3e-6 at z ≤ 1.5.
    """
    chair = generate("chair", 3)
    largest_radius = max(p.size[0] for p in chair.primitives if p.kind == "cylinder")
    prism_gap = largest_radius * (1.0 - np.cos(np.pi / DEFAULT_SECTIONS))
    renderer = DepthNormalRenderer(48, 48)
    try:
        for direction in CHAIR_VIEWS:
            K, poses = sphere_cameras(48, directions=torch.tensor([direction], dtype=torch.float64))
            traced = trace_depth(
                chair_sdf(chair), K, poses[0], 48, 48, TracingSettings(normals="central")
            )
            view = renderer.render(chair.mesh(), K.numpy(), poses[0].numpy())
            keep = torch.from_numpy(interior(view.mask))
            mesh_mask = torch.from_numpy(view.mask)
            assert torch.equal(traced.mask[keep], mesh_mask[keep])
            inside = keep & mesh_mask
            assert inside.sum() > 150
            _, _, rays = object_rays(K, poses[0], 48, 48)
            cos = -(traced.normals * rays).sum(-1)
            error = (traced.depth - torch.from_numpy(view.depth).double()).abs()
            assert (error[inside] <= (TAU + prism_gap) / cos[inside] + 3e-6).all()
            angle = angle_degrees(traced.normals, torch.from_numpy(view.normals).double())
            assert angle[inside].max() < 180.0 / DEFAULT_SECTIONS + 0.05
    finally:
        renderer.close()


def test_depth_gradient_wrt_the_radius_matches_its_closed_form_and_finite_differences():
    """z(r) = t_near(r) d_z with t_near = −b − √(b² − |o|² + r²): dz/dr = −d_z / cos α. The tracer's
    gradient steps give that times 1 − (1 − cos α)^grad_steps (TracingSettings.grad_steps)."""
    K, pose = camera((0.3, 0.5, 0.8), height=24, width=24)
    settings = TracingSettings(threshold=1e-10)  # float64: the depth itself is then exact to ~1e-10
    radius = torch.tensor(0.4, dtype=torch.float64, requires_grad=True)
    traced = trace_depth(sphere_sdf(radius), K, pose, 24, 24, settings)
    hit, _, _, cos = sphere_closed_form(K, pose, 24, 24, 0.4)
    pixels = (traced.mask & hit).nonzero()
    assert len(pixels) > 100
    gradient = torch.stack(
        [
            torch.autograd.grad(traced.depth[i, j], radius, retain_graph=True)[0]
            for i, j in pixels.tolist()
        ]
    )
    _, z_per_distance, _ = object_rays(K, pose, 24, 24)
    closed = (-z_per_distance / cos)[pixels[:, 0], pixels[:, 1]]
    c = cos[pixels[:, 0], pixels[:, 1]]
    torch.testing.assert_close(
        gradient, closed * (1 - (1 - c) ** settings.grad_steps), rtol=1e-6, atol=0.0
    )
    head_on = c > 0.95  # (1 − cos α)³ < 1.3e-4
    assert head_on.sum() > 20
    torch.testing.assert_close(gradient[head_on], closed[head_on], rtol=2e-4, atol=0.0)
    step = 1e-4
    with torch.no_grad():
        plus, minus = (
            trace_depth(sphere_sdf(0.4 + s), K, pose, 24, 24, settings).depth for s in (step, -step)
        )
    finite = ((plus - minus) / (2 * step))[pixels[:, 0], pixels[:, 1]]
    torch.testing.assert_close(gradient[head_on], finite[head_on], rtol=5e-4, atol=0.0)


def test_no_gradient_flows_under_no_grad_and_the_counters_add_up():
    radius = torch.tensor(0.3, dtype=torch.float64, requires_grad=True)
    K, pose = camera((0.3, 0.5, 0.8), height=16, width=16)
    with torch.no_grad():
        traced = trace_depth(sphere_sdf(radius), K, pose, 16, 16, TracingSettings(levels=(1,)))
    assert not traced.depth.requires_grad and not traced.normals.requires_grad
    calls = []
    counted = trace_depth(
        lambda p: calls.append(len(p)) or sphere_sdf(0.3)(p),
        K,
        pose,
        16,
        16,
        TracingSettings(levels=(1,)),
    )
    hits = int(counted.mask.sum())
    assert counted.sdf_points == sum(calls) and len(calls) == counted.steps + DEFAULT.grad_steps + 1
    # gradient steps, normals
    assert calls[-DEFAULT.grad_steps - 1 :] == [hits] * (DEFAULT.grad_steps + 1)
    calls.clear()
    depth_only = trace_depth(
        lambda p: calls.append(len(p)) or sphere_sdf(0.3)(p),
        K,
        pose,
        16,
        16,
        TracingSettings(levels=(1,), normals="none"),
    )
    # no normals' call
    assert depth_only.normals is None and len(calls) == counted.steps + DEFAULT.grad_steps
    torch.testing.assert_close(depth_only.depth, counted.depth)


def test_float32_inputs_give_float32_images():
    K, pose = camera((0.3, 0.5, 0.8), height=16, width=16)
    traced = trace_depth(sphere_sdf(0.3), K.float(), pose.float(), 16, 16)
    assert traced.depth.dtype == traced.normals.dtype == torch.float32
    hit, depth, _, _ = sphere_closed_form(K, pose, 16, 16, 0.3)
    keep = torch.from_numpy(interior(hit)) & hit
    assert (traced.depth.double() - depth).abs()[keep].max() < 1e-3


@pytest.mark.gpu
def test_cuda_matches_cpu():
    K, pose = camera((0.3, 0.5, 0.8), height=48, width=48)
    cpu = trace_depth(box_sdf(**BOX), K, pose, 48, 48)
    box = {name: value.cuda() for name, value in BOX.items()}
    gpu = trace_depth(box_sdf(**box), K.cuda(), pose.cuda(), 48, 48)
    assert gpu.depth.device.type == gpu.normals.device.type == "cuda"
    assert (gpu.mask.cpu() != cpu.mask).sum() <= 2  # rounding may tip a ray at its last step
    both = gpu.mask.cpu() & cpu.mask
    assert both.sum() > 300 and (gpu.depth.cpu() - cpu.depth)[both].abs().max() < 1e-4


def test_bad_inputs_name_what_was_wrong():
    K, pose = camera((0.3, 0.5, 0.8), height=8, width=8)
    sdf = sphere_sdf(0.3)
    with pytest.raises(
        ValueError, match=r"intrinsics must be a floating-point tensor of shape \(3, 3\)"
    ):
        trace_depth(sdf, K[:2], pose, 8, 8)
    with pytest.raises(ValueError, match="cam_to_obj contains NaN"):
        trace_depth(sdf, K, pose.clone().fill_(float("nan")), 8, 8)
    with pytest.raises(ValueError, match="share dtype"):
        trace_depth(sdf, K.float(), pose, 8, 8)
    with pytest.raises(ValueError, match="image size"):
        trace_depth(sdf, K, pose, 0, 8)
    with pytest.raises(ValueError, match=r"shape \(\d+,\) for points"):
        trace_depth(lambda p: sdf(p)[:, None], K, pose, 8, 8)
    with pytest.raises(ValueError, match="non-finite values"):
        trace_depth(lambda p: sdf(p) / (p[:, 0] > 0), K, pose, 8, 8)
    chair = generate("chair", 3)
    with pytest.raises(ValueError, match="normals='central'"):
        trace_depth(chair_sdf(chair), K, pose, 8, 8)  # numpy: no autograd graph
    with pytest.raises(RuntimeError, match="inference_mode"), torch.inference_mode():
        trace_depth(sdf, K, pose, 8, 8)
    for bad in (
        dict(omega=2.0),
        dict(levels=(4, 3, 1)),
        dict(levels=(2,)),
        dict(normals="sobel"),
        dict(threshold=0.0),
        dict(max_steps=0),
        dict(grad_steps=-1),
        dict(max_step=0.0),
        dict(level_steps=(3, 44)),
        dict(level_steps=(3, 0, 44)),
        dict(chunk_points=0),
    ):
        with pytest.raises(ValueError, match="TracingSettings"):
            TracingSettings(**bad)
