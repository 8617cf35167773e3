"""The 7-D viewing condition against its closed form, and ``invert_rigid`` against numpy's inverse
(the camera poses it is built from)."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from geometry.rotations import random_rotations
from geometry.transforms import invert_affine, invert_rigid, sim3_matrix
from geometry.view_condition import VIEW_CONDITION_DIM, view_condition


def random_setup(n, seed):
    """Intrinsics with fx ≠ fy and an off-centre principal point, affine camera → object maps with
    anisotropic scale, and non-square boxes anywhere in a 40 x 64 image."""
    rng = np.random.default_rng(seed)
    intrinsics = np.tile(np.eye(3), (n, 1, 1))
    intrinsics[:, 0, 0], intrinsics[:, 1, 1] = rng.uniform(40, 80, n), rng.uniform(40, 80, n)
    intrinsics[:, 0, 2], intrinsics[:, 1, 2] = rng.uniform(20, 44, n), rng.uniform(12, 28, n)
    cam_to_obj = np.tile(np.eye(4), (n, 1, 1))
    cam_to_obj[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix() * rng.uniform(
        0.5, 2.0, (n, 1, 3)
    )
    cam_to_obj[:, :3, 3] = rng.normal(size=(n, 3)) * 2
    corner = rng.uniform([-0.5, -0.5], [40, 25], (n, 2))
    size = rng.uniform([2, 2], [24, 15], (n, 2))
    boxes = np.concatenate([corner, corner + size], axis=1)
    return intrinsics, cam_to_obj, boxes


def closed_form(intrinsics, cam_to_obj, box, image_size, frame="camera"):
    fx, fy, cx, cy = intrinsics[0, 0], intrinsics[1, 1], intrinsics[0, 2], intrinsics[1, 2]
    centre_u, centre_v = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    ray = np.array([(centre_u - cx) / fx, (centre_v - cy) / fy, 1.0])
    if frame == "object":
        ray = cam_to_obj[:3, :3] @ ray
    ratio = math.hypot(*image_size) / math.hypot(box[2] - box[0], box[3] - box[1])
    return np.concatenate([cam_to_obj[:3, 3], ray / np.linalg.norm(ray), [ratio]])


@pytest.mark.parametrize("frame", ["camera", "object"])
def test_view_condition_matches_the_closed_form(frame):
    intrinsics, cam_to_obj, boxes = random_setup(16, seed=1)
    condition = view_condition(
        torch.from_numpy(intrinsics),
        torch.from_numpy(cam_to_obj),
        (40, 64),
        torch.from_numpy(boxes),
        direction_frame=frame,
    )
    assert condition.shape == (16, VIEW_CONDITION_DIM) == (16, 7)
    for n in range(16):
        expected = closed_form(intrinsics[n], cam_to_obj[n], boxes[n], (40, 64), frame)
        torch.testing.assert_close(condition[n], torch.from_numpy(expected), rtol=0, atol=1e-12)
    if frame == "camera":
        default = view_condition(
            torch.from_numpy(intrinsics),
            torch.from_numpy(cam_to_obj),
            (40, 64),
            torch.from_numpy(boxes),
        )
        torch.testing.assert_close(default, condition, rtol=0, atol=0)


def test_view_condition_broadcasts_shared_intrinsics_and_pose():
    intrinsics, cam_to_obj, boxes = random_setup(5, seed=2)
    boxes = boxes.reshape(5, 1, 4).repeat(3, 1)  # (5, 3, 4) boxes, one K and one pose per row
    condition = view_condition(
        torch.from_numpy(intrinsics[:, None]),
        torch.from_numpy(cam_to_obj[:, None]),
        (30, 50),
        torch.from_numpy(boxes),
    )
    assert condition.shape == (5, 3, 7)
    shared = view_condition(
        torch.from_numpy(intrinsics[0]),
        torch.from_numpy(cam_to_obj[0]),
        (30, 50),
        torch.from_numpy(boxes[:, 0]),
    )
    assert shared.shape == (5, 7)
    for n in range(5):
        torch.testing.assert_close(
            condition[n, 1],
            torch.from_numpy(closed_form(intrinsics[n], cam_to_obj[n], boxes[n, 1], (30, 50))),
        )
        torch.testing.assert_close(
            shared[n],
            torch.from_numpy(closed_form(intrinsics[0], cam_to_obj[0], boxes[n, 0], (30, 50))),
        )


def test_view_condition_broadcasts_one_box_over_per_view_intrinsics():
    """One box for N views: the batch comes from the intrinsics (and the pose, shared or per
    view)."""
    intrinsics, cam_to_obj, boxes = random_setup(4, seed=4)
    box = torch.from_numpy(boxes[0])
    per_view = view_condition(
        torch.from_numpy(intrinsics), torch.from_numpy(cam_to_obj), (40, 64), box
    )
    shared_pose = view_condition(
        torch.from_numpy(intrinsics), torch.from_numpy(cam_to_obj[0]), (40, 64), box
    )
    assert per_view.shape == shared_pose.shape == (4, 7)
    for n in range(4):
        torch.testing.assert_close(
            per_view[n],
            torch.from_numpy(closed_form(intrinsics[n], cam_to_obj[n], boxes[0], (40, 64))),
        )
        torch.testing.assert_close(
            shared_pose[n],
            torch.from_numpy(closed_form(intrinsics[n], cam_to_obj[0], boxes[0], (40, 64))),
        )


def test_the_condition_tells_where_the_box_is_and_how_big():
    """A box right of / below the principal point turns the camera-frame ray right / down; half the
    box doubles the ratio; the position ignores the box."""
    intrinsics = torch.tensor(
        [[50.0, 0.0, 31.5], [0.0, 40.0, 23.5], [0.0, 0.0, 1.0]], dtype=torch.float64
    )
    pose = torch.from_numpy(random_setup(1, seed=3)[1][0])
    centred = torch.tensor([21.5, 13.5, 41.5, 33.5], dtype=torch.float64)  # centre (31.5, 23.5)
    right = centred + torch.tensor([50.0, 0.0, 50.0, 0.0], dtype=torch.float64)
    down = centred + torch.tensor([0.0, 40.0, 0.0, 40.0], dtype=torch.float64)
    small = torch.tensor([26.5, 18.5, 36.5, 28.5], dtype=torch.float64)
    condition = view_condition(
        intrinsics, pose, (48, 64), torch.stack([centred, right, down, small])
    )
    r = 1 / math.sqrt(2)
    torch.testing.assert_close(
        condition[:, 3:6],
        torch.tensor([[0, 0, 1], [r, 0, r], [0, r, r], [0, 0, 1]], dtype=torch.float64),
    )
    torch.testing.assert_close(
        condition[:, 6],
        torch.tensor(
            [math.hypot(48, 64) / math.hypot(20, 20)] * 3
            + [math.hypot(48, 64) / math.hypot(10, 10)],
            dtype=torch.float64,
        ),
    )
    torch.testing.assert_close(condition[:, :3], pose[:3, 3].expand(4, 3))


def test_camera_position_in_the_estimated_object_frame():
    """Built as ``invert_affine(sim3_matrix(R, s, p)) @ T_world_cam``: c_obj = diag(1/s) Rᵀ (c −
    p)."""
    rotation = torch.from_numpy(Rotation.random(4, random_state=5).as_matrix())
    scale = torch.tensor(
        [[0.7, 1.2, 1.0], [1.3, 0.8, 0.9], [1.0, 1.0, 1.0], [0.75, 0.95, 1.25]], dtype=torch.float64
    )
    translation = torch.randn(4, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    cam_to_world = torch.eye(4, dtype=torch.float64).repeat(4, 1, 1)
    cam_to_world[:, :3, :3] = torch.from_numpy(Rotation.random(4, random_state=6).as_matrix())
    cam_to_world[:, :3, 3] = torch.tensor(
        [[1.0, 2.0, -3.0], [0.0, 0.0, 0.0], [0.5, -0.5, 0.2], [3, 1, 1]]
    )
    cam_to_obj = invert_affine(sim3_matrix(rotation, scale, translation)) @ cam_to_world
    intrinsics = torch.tensor(
        [[60.0, 0.0, 20.0], [0.0, 55.0, 30.0], [0.0, 0.0, 1.0]], dtype=torch.float64
    )
    condition = view_condition(
        intrinsics, cam_to_obj, (48, 64), torch.tensor([3.5, 7.5, 30.5, 20.5], dtype=torch.float64)
    )
    for n in range(4):
        expected = (
            rotation[n].numpy().T
            @ (cam_to_world[n, :3, 3] - translation[n]).numpy()
            / scale[n].numpy()
        )
        torch.testing.assert_close(condition[n, :3], torch.from_numpy(expected))


@pytest.mark.parametrize(
    "box",
    [
        [1.0, 1.0, 1.0, 2.0],
        [1.0, 1.0, 2.0, 1.0],
        [2.0, 1.0, 1.0, 3.0],
        [1.0, 3.0, 2.0, 1.0],
        [0.0, float("nan"), 1.0, 2.0],
        [0.0, 0.0, float("inf"), 2.0],
    ],
)
def test_bad_boxes_are_refused(box):
    good = torch.tensor([0.0, 0.0, 1.0, 1.0])
    with pytest.raises(
        ValueError,
        match=r"^view_condition: box must be finite with u_max > u_min and v_max > v_min$",
    ):
        view_condition(torch.eye(3), torch.eye(4), (4, 4), torch.stack([good, torch.tensor(box)]))
    view_condition(torch.eye(3), torch.eye(4), (4, 4), good)  # the good one alone is accepted


def test_bad_frame_name_is_refused():
    with pytest.raises(
        ValueError, match="direction_frame must be 'camera' or 'object', got 'world'"
    ):
        view_condition(
            torch.eye(3), torch.eye(4), (4, 4), torch.tensor([0.0, 0.0, 1.0, 1.0]), "world"
        )


# ---------------------------------------------------------------------------------------------
# invert_rigid


def test_invert_rigid_matches_numpy():
    rng = np.random.default_rng(0)
    matrices = np.tile(np.eye(4), (2, 5, 1, 1))
    matrices[..., :3, :3] = Rotation.random(10, random_state=1).as_matrix().reshape(2, 5, 3, 3)
    matrices[..., :3, 3] = rng.normal(size=(2, 5, 3)) * 3
    inverse = invert_rigid(torch.from_numpy(matrices))
    assert inverse.shape == (2, 5, 4, 4)
    torch.testing.assert_close(
        inverse, torch.from_numpy(np.linalg.inv(matrices)), rtol=0, atol=1e-12
    )
    assert torch.equal(
        inverse[..., 3, :], torch.tensor([0.0, 0, 0, 1], dtype=torch.float64).expand(2, 5, 4)
    )
    # exactly Rᵀ in the rotation block, and the inverse's inverse is the matrix again
    assert torch.equal(inverse[..., :3, :3], torch.from_numpy(matrices[..., :3, :3]).mT)
    torch.testing.assert_close(
        invert_rigid(inverse), torch.from_numpy(matrices), rtol=0, atol=1e-12
    )
    single = invert_rigid(torch.from_numpy(matrices[0, 0]).float())
    assert single.shape == (4, 4) and single.dtype == torch.float32
    torch.testing.assert_close(single, torch.from_numpy(np.linalg.inv(matrices[0, 0])).float())


def test_view_condition_by_hand():
    intrinsics = torch.tensor([[100.0, 0.0, 49.5], [0.0, 100.0, 39.5], [0.0, 0.0, 1.0]])
    cam_to_obj = torch.eye(4)
    cam_to_obj[:3, 3] = torch.tensor([0.1, 0.2, -2.0])
    # centre (149.5, 39.5): 100 px right = 45 degrees
    boxes = torch.tensor(
        [
            [39.5, 19.5, 59.5, 59.5],  # centred on the principal point, 20 x 40 pixels
            [139.5, 29.5, 159.5, 49.5],
        ]
    )
    condition = view_condition(intrinsics, cam_to_obj, (80, 100), boxes)
    assert condition.shape == (2, 7)
    torch.testing.assert_close(condition[:, :3], torch.tensor([[0.1, 0.2, -2.0]] * 2))
    torch.testing.assert_close(condition[0, 3:6], torch.tensor([0.0, 0.0, 1.0]))
    torch.testing.assert_close(condition[1, 3:6], torch.tensor([1.0, 0.0, 1.0]) / math.sqrt(2.0))
    torch.testing.assert_close(
        condition[:, 6],
        torch.tensor(
            [math.hypot(100, 80) / math.hypot(20, 40), math.hypot(100, 80) / math.hypot(20, 20)]
        ),
    )
    # in the object frame: the camera rotated by 90 degrees about y maps camera +z to object +x
    rotated = cam_to_obj.clone()
    rotated[:3, :3] = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    in_object = view_condition(intrinsics, rotated, (80, 100), boxes[0], direction_frame="object")
    torch.testing.assert_close(in_object[3:6], torch.tensor([1.0, 0.0, 0.0]))


def test_view_condition_of_a_real_camera_and_estimate():
    """The camera centre in the estimated object frame is diag(1/s) R^T (c - p)."""
    g = torch.Generator().manual_seed(3)
    rotation, scale, translation = (
        random_rotations(1, generator=g)[0],
        torch.tensor([0.8, 1.1, 1.3]),
        torch.randn(3),
    )
    cam_to_world = torch.eye(4)
    cam_to_world[:3, :3] = random_rotations(1, generator=g)[0]
    cam_to_world[:3, 3] = torch.randn(3)
    cam_to_obj = invert_affine(sim3_matrix(rotation, scale, translation)) @ cam_to_world
    intrinsics = torch.tensor([[60.0, 0.0, 63.5], [0.0, 60.0, 63.5], [0.0, 0.0, 1.0]])
    full = torch.tensor([-0.5, -0.5, 127.5, 127.5])
    condition = view_condition(intrinsics, cam_to_obj, (128, 128), full)
    expected_centre = rotation.T @ (cam_to_world[:3, 3] - translation) / scale
    torch.testing.assert_close(condition[:3], expected_centre)
    # whole image: ratio 1
    torch.testing.assert_close(condition[3:], torch.tensor([0.0, 0.0, 1.0, 1.0]))


def test_view_condition_refuses_an_empty_or_non_finite_box():
    intrinsics = torch.eye(3)
    with pytest.raises(ValueError, match="box"):
        view_condition(intrinsics, torch.eye(4), (4, 4), torch.tensor([1.0, 1.0, 1.0, 2.0]))
    with pytest.raises(ValueError, match="box"):
        view_condition(
            intrinsics, torch.eye(4), (4, 4), torch.tensor([0.0, float("nan"), 1.0, 2.0])
        )
