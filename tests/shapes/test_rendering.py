"""The renderer against closed forms: spheres, ellipsoids and boxes seen from known cameras."""

import pickle
import warnings

import numpy as np
import pytest
import torch
import trimesh
from scipy.ndimage import binary_erosion, maximum_filter, minimum_filter

from geometry.cameras import intrinsics_from_fov, look_at
from geometry.rotations import random_rotations
from geometry.transforms import sim3_matrix
from shapes.rendering import DepthNormalRenderer

SIZE = 96


@pytest.fixture(scope="module")
def renderer():
    renderer = DepthNormalRenderer(SIZE, SIZE)
    yield renderer
    renderer.close()


def camera(eye, target=(0.0, 0.0, 0.0)):
    pose = look_at(
        torch.tensor(eye, dtype=torch.float64), torch.tensor(target, dtype=torch.float64)
    )
    return intrinsics_from_fov(50.0, SIZE, SIZE, dtype=torch.float64).numpy(), pose.numpy()


def camera_rays(K, pose):
    """World-frame unit rays, their camera z components and camera-frame rays, directly from K."""
    v, u = np.mgrid[0:SIZE, 0:SIZE].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    return rays @ pose[:3, :3].T, rays[..., 2], rays


def interior(mask):
    """Pixels whose whole 3×3 neighbourhood agrees: silhouette pixels are excepted."""
    return binary_erosion(mask, np.ones((3, 3))) | binary_erosion(~mask, np.ones((3, 3)))


def angle_degrees(a, b):
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def ellipsoid_closed_form(K, pose, rotation, scale, centre):
    """Hit mask, z-depth, camera normals and camera rays of the ellipsoid R·diag(s)·(unit sphere) +
    c."""
    world_dirs, z_per_distance, camera_dirs = camera_rays(K, pose)
    origin = (pose[:3, 3] - centre) @ rotation / scale  # camera centre in the unit-sphere frame
    dirs = world_dirs @ rotation / scale
    a = (dirs * dirs).sum(-1)
    b = (dirs * origin).sum(-1)
    c = origin @ origin - 1.0
    disc = b * b - a * c
    hit = disc > 0
    t = (-b - np.sqrt(np.where(hit, disc, 0.0))) / a
    local = origin + t[..., None] * dirs
    normal_world = (local / scale) @ rotation.T  # gradient of |S^-1 R^T (x - c)|^2
    normal_cam = normal_world @ pose[:3, :3]
    normal_cam /= np.linalg.norm(normal_cam, axis=-1, keepdims=True)
    return hit, np.where(hit, t * z_per_distance, 0.0), normal_cam, camera_dirs


@pytest.mark.parametrize("eye", [(0.0, 0.0, -2.0), (1.1, 0.9, 1.4), (0.0, 2.5, 0.0)])
def test_sphere_depth_and_normals_match_closed_form(renderer, eye):
    radius = 0.5
    sphere = trimesh.creation.icosphere(subdivisions=6, radius=radius)
    K, pose = camera(eye)
    view = renderer.render(sphere, K, pose)
    hit, depth, normals, rays = ellipsoid_closed_form(
        K, pose, np.eye(3), np.full(3, radius), np.zeros(3)
    )
    keep = interior(hit)
    assert np.array_equal(view.mask[keep], hit[keep])
    inside = keep & hit
    assert inside.sum() > 500
    relative = np.abs(view.depth[inside] - depth[inside]) / depth[inside]
    assert relative.max() < 1e-4
    assert angle_degrees(view.normals[inside], normals[inside]).max() < 1.0
    assert (view.depth[~view.mask] == 0).all() and (view.normals[~view.mask] == 0).all()
    assert ((view.normals[inside] * rays[inside]).sum(-1) < 0).all()  # facing the camera


def test_anisotropic_object_pose_renders_the_ellipsoid(renderer):
    sphere = trimesh.creation.icosphere(subdivisions=6, radius=1.0)
    rotation = random_rotations(1, torch.Generator().manual_seed(4), dtype=torch.float64)[0]
    scale = torch.tensor([0.25, 0.45, 0.35], dtype=torch.float64)
    centre = torch.tensor([0.1, -0.05, 0.2], dtype=torch.float64)
    obj_to_world = sim3_matrix(rotation, scale, centre).numpy()
    K, pose = camera((0.9, 0.7, -1.6), target=centre.tolist())
    view = renderer.render(sphere, K, pose, obj_to_world)
    hit, depth, normals, _ = ellipsoid_closed_form(
        K, pose, rotation.numpy(), scale.numpy(), centre.numpy()
    )
    keep = interior(hit)
    inside = keep & hit
    assert inside.sum() > 500
    assert np.array_equal(view.mask[keep], hit[keep])
    assert (np.abs(view.depth[inside] - depth[inside]) / depth[inside]).max() < 1e-4
    assert angle_degrees(view.normals[inside], normals[inside]).max() < 1.0


def box_closed_form(K, pose, half):
    """Slab-method hits of the axis-aligned box [-half, half]: mask, z-depth, camera normals, face
    ids."""
    world_dirs, z_per_distance, _ = camera_rays(K, pose)
    origin = pose[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (-half - origin) / world_dirs
        t1 = (half - origin) / world_dirs
    t_enter = np.minimum(t0, t1)
    axis = t_enter.argmax(-1)
    t_near = t_enter.max(-1)
    t_far = np.maximum(t0, t1).min(-1)
    hit = (t_near < t_far) & (t_near > 0)
    normal_world = np.zeros(world_dirs.shape)
    sign = -np.sign(np.take_along_axis(world_dirs, axis[..., None], -1)[..., 0])
    np.put_along_axis(normal_world, axis[..., None], sign[..., None], -1)
    face = np.where(hit, axis * 2 + (sign > 0) + 1, 0)
    return hit, np.where(hit, t_near * z_per_distance, 0.0), normal_world @ pose[:3, :3], face


@pytest.mark.parametrize("eye", [(0.9, 0.7, -1.3), (-1.2, -0.8, 0.9)])
def test_box_depth_and_normals_match_closed_form(renderer, eye):
    half = np.array([0.3, 0.2, 0.4])
    box = trimesh.creation.box(extents=2 * half)
    K, pose = camera(eye)
    view = renderer.render(box, K, pose)
    hit, depth, normals, face = box_closed_form(K, pose, half)
    # no edges, no silhouettes
    same_face = maximum_filter(face, size=3) == minimum_filter(face, size=3)
    inside = same_face & hit
    assert inside.sum() > 500 and len(np.unique(face[inside])) == 3  # three faces visible
    assert np.array_equal(view.mask[same_face], hit[same_face])
    assert (np.abs(view.depth[inside] - depth[inside]) / depth[inside]).max() < 1e-4
    assert angle_degrees(view.normals[inside], normals[inside]).max() < 0.05  # float32 normals


def test_inverted_winding_gives_the_same_normals(renderer):
    box = trimesh.creation.box(extents=[0.5, 0.5, 0.5])
    flipped = trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False)
    K, pose = camera((0.8, 0.6, -1.0))
    a, b = renderer.render(box, K, pose), renderer.render(flipped, K, pose)
    assert np.array_equal(a.mask, b.mask)
    np.testing.assert_allclose(a.normals, b.normals, atol=1e-6)


def test_zero_area_faces_render_as_without_them_and_warn_nowhere(renderer):
    """A real CAD's zero-area faces (coincident or collinear corners) printed ``RuntimeWarning:
    invalid value`` in every process: their normal is 0, and was divided by its length."""
    box = trimesh.creation.box(extents=[0.5, 0.4, 0.6])
    vertices = np.concatenate([box.vertices, [[0.1, 0.1, 0.3]]])  # a point on the +z face
    faces = np.concatenate([box.faces, [[0, 1, 1], [0, 6, 0], [0, 8, 8]]])
    degenerate = trimesh.Trimesh(vertices, faces, process=False)
    assert (degenerate.area_faces[-3:] == 0).all()
    K, pose = camera((0.9, 0.7, -1.3))
    expected = renderer.render(box, K, pose)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        view = renderer.render(degenerate, K, pose)
    assert np.array_equal(view.mask, expected.mask) and np.array_equal(view.depth, expected.depth)
    np.testing.assert_array_equal(view.normals, expected.normals)  # finite, unit on the mask


def test_pickled_renderer_keeps_only_its_settings_and_renders_again(renderer):
    box = trimesh.creation.box(extents=[0.5, 0.5, 0.5])
    K, pose = camera((0.8, 0.6, -1.0))
    expected = renderer.render(box, K, pose)
    clone = pickle.loads(pickle.dumps(renderer))
    assert clone._scene is None and clone.height == SIZE
    view = clone.render(box, K, pose)
    np.testing.assert_array_equal(view.depth, expected.depth)
    clone.close()


def test_bad_inputs_name_the_field(renderer):
    box = trimesh.creation.box()
    K, pose = camera((0.0, 0.0, -2.0))
    with pytest.raises(ValueError, match="intrinsics"):
        renderer.render(box, K[:2], pose)
    bad = pose.copy()
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="cam_to_world contains NaN"):
        renderer.render(box, K, bad)
    with pytest.raises(ValueError, match="rigid"):
        renderer.render(box, K, pose * 2)
    shear = np.eye(4)
    shear[0, 1] = 0.5
    with pytest.raises(ValueError, match="shear"):
        renderer.render(box, K, pose, shear)
    with pytest.raises(ValueError, match="non-empty"):
        renderer.render(trimesh.Trimesh(), K, pose)


def test_renderers_of_different_sizes_share_the_process_context(renderer):
    box = trimesh.creation.box(extents=[0.5, 0.5, 0.5])
    K, pose = camera((0.8, 0.6, -1.0))
    small = DepthNormalRenderer(SIZE // 2, SIZE // 2)
    K_small = intrinsics_from_fov(50.0, SIZE // 2, SIZE // 2, dtype=torch.float64).numpy()
    first = renderer.render(box, K, pose)
    assert small.render(box, K_small, pose).depth.shape == (SIZE // 2, SIZE // 2)
    small.close()
    np.testing.assert_array_equal(renderer.render(box, K, pose).depth, first.depth)


def _render_in_forked_child(queue):
    try:
        DepthNormalRenderer(8, 8).render(trimesh.creation.box(), np.eye(3), np.eye(4))
        queue.put("rendered")
    except RuntimeError as error:
        queue.put(str(error))


def test_forked_child_gets_a_clear_error_instead_of_a_hang(renderer):
    import multiprocessing

    renderer.render(trimesh.creation.box(), *camera((0.0, 0.0, -2.0)))  # the parent has used EGL
    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    child = context.Process(target=_render_in_forked_child, args=(queue,))
    child.start()
    message = queue.get(timeout=60)
    child.join(timeout=60)
    assert "spawn" in message
