"""Object masks from the aligned model: a box on a floor behind an occluder, with depth holes,
against the scene's geometry (separate renders of each part and a closed-form floor)."""

import dataclasses

import numpy as np
import pytest
import trimesh

from datamodules.object_masks import MaskPolicy, ObjectMask, object_mask
from shapes.rendering import DepthNormalRenderer

HEIGHT, WIDTH = 48, 64
K = np.array([[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]])
CAMERA = np.array(
    [[1.0, 0.0, 0.0, 0.2], [0.0, 1.0, 0.0, -0.1], [0.0, 0.0, 1.0, -1.0], [0.0, 0.0, 0.0, 1.0]]
)
BOX = trimesh.creation.box(extents=(0.6, 0.48, 0.64))  # canonical: bbox-centred, unit diagonal
ANGLE, SCALE, CENTRE = 0.4, np.array([1.2, 1.5, 1.0]), np.array([0.1, 0.0, 1.0])
FLOOR_Y = 0.24 * SCALE[1]  # the box stands on the floor (world +y points down, as the camera's)


def box_pose():
    c, s = np.cos(ANGLE), np.sin(ANGLE)
    pose = np.eye(4)
    pose[:3, :3] = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]) * SCALE
    pose[:3, 3] = CENTRE
    return pose


@pytest.fixture(scope="module")
def renderer():
    renderer = DepthNormalRenderer(HEIGHT, WIDTH)
    yield renderer
    renderer.close()


@pytest.fixture(scope="module")
def parts(renderer):
    """Renders of the box (its vertices moved into the world, so not through ``obj_to_world``) and
    of a nearer occluder box, both in world coordinates, and the floor's depth in closed form."""
    box = renderer.render(BOX.copy().apply_transform(box_pose()), K, CAMERA)
    occluder_mesh = trimesh.creation.box(extents=(0.3, 0.3, 0.1))
    occluder_mesh.apply_translation((0.0, -0.1, 0.0))  # 1 m from the camera, 0.7 m before the box
    occluder = renderer.render(occluder_mesh, K, CAMERA)
    v = np.arange(HEIGHT, dtype=np.float64)[:, None] - K[1, 2]
    floor_height = FLOOR_Y - CAMERA[1, 3]  # below the camera centre, along its y
    floor = np.broadcast_to(
        np.where(v > 0, K[1, 1] * floor_height / np.where(v > 0, v, 1.0), 0.0), (HEIGHT, WIDTH)
    )
    return box, occluder, floor


def nearest(*depths):
    """The nearest positive depth per pixel (0 where none): what a sensor sees of these surfaces."""
    stacked = np.stack([np.where(d > 0, d, np.inf) for d in depths])
    near = stacked.min(0)
    return np.where(np.isfinite(near), near, 0.0)


def test_the_mask_is_the_unoccluded_measured_box(renderer, parts):
    box, occluder, floor = parts
    holes = np.zeros((HEIGHT, WIDTH), dtype=bool)
    holes[20:26, 30:38] = True  # no measurement here
    holes[np.random.default_rng(0).random((HEIGHT, WIDTH)) < 0.05] = True
    observed = np.where(holes, 0.0, nearest(box.depth, occluder.depth, floor))

    result = object_mask(renderer, BOX, box_pose(), K, CAMERA, observed)

    occluded = occluder.mask & (occluder.depth < box.depth)
    expected = box.mask & ~occluded & ~holes
    assert isinstance(result, ObjectMask)
    np.testing.assert_array_equal(result.mask, expected)
    assert result.rendered_pixels == box.mask.sum()
    assert result.kept_pixels == expected.sum()
    # the scene tests each rule: part of the box is occluded, part unmeasured, the floor is measured
    # around it
    assert (
        (box.mask & occluded).sum() > 20 and (box.mask & holes).sum() > 20 and expected.sum() > 100
    )
    assert (~box.mask & (observed > 0)).sum() > 500
    # a tolerance wider than the scene keeps the occluded pixels but never the unmeasured ones
    wide = object_mask(renderer, BOX, box_pose(), K, CAMERA, observed, tolerance=10.0)
    np.testing.assert_array_equal(wide.mask, box.mask & ~holes)


@pytest.mark.parametrize(
    ("offset", "tolerance", "kept"),
    [
        (0.05, 0.1, True),
        (-0.05, 0.1, True),
        (0.15, 0.1, False),
        (-0.15, 0.1, False),
        (0.15, 0.2, True),
    ],
)
def test_depths_agree_within_the_tolerance(renderer, parts, offset, tolerance, kept):
    box = parts[0]
    observed = np.where(box.mask, box.depth + offset, 0.0)
    result = object_mask(renderer, BOX, box_pose(), K, CAMERA, observed, tolerance=tolerance)
    np.testing.assert_array_equal(result.mask, box.mask if kept else np.zeros_like(box.mask))
    assert result.rendered_pixels == box.mask.sum() > 100


def test_bad_inputs_are_refused_by_name(renderer, parts):
    observed = parts[0].depth.astype(np.float64)
    with pytest.raises(
        ValueError, match=r"observed_depth has shape \(48, 63\), the renderer draws \(48, 64\)"
    ):
        object_mask(renderer, BOX, box_pose(), K, CAMERA, observed[:, :63])
    bad = observed.copy()
    bad[3, 4] = np.nan
    with pytest.raises(ValueError, match="observed_depth contains NaN or inf"):
        object_mask(renderer, BOX, box_pose(), K, CAMERA, bad)
    bad[3, 4] = -1.0
    with pytest.raises(ValueError, match="observed_depth must be non-negative"):
        object_mask(renderer, BOX, box_pose(), K, CAMERA, bad)
    with pytest.raises(ValueError, match="tolerance must be positive"):
        object_mask(renderer, BOX, box_pose(), K, CAMERA, observed, tolerance=0.0)
    camera = CAMERA.copy()
    camera[0, 3] = np.inf
    with pytest.raises(ValueError, match="cam_to_world contains NaN or inf"):
        object_mask(renderer, BOX, box_pose(), K, camera, observed)
    pose = box_pose()
    pose[1, 1] = np.nan
    with pytest.raises(ValueError, match="obj_to_world contains NaN or inf"):
        object_mask(renderer, BOX, pose, K, CAMERA, observed)


def test_the_policy_counts_kept_pixels():
    policy = MaskPolicy()
    assert (policy.tolerance, policy.min_pixels) == (0.1, 400)
    empty = np.zeros((2, 2), dtype=bool)
    assert policy.visible(ObjectMask(empty, rendered_pixels=5000, kept_pixels=400))
    assert not policy.visible(ObjectMask(empty, rendered_pixels=5000, kept_pixels=399))
    assert MaskPolicy(min_pixels=10).visible(ObjectMask(empty, rendered_pixels=10, kept_pixels=10))
    with pytest.raises(dataclasses.FrozenInstanceError):
        policy.tolerance = 0.2
    with pytest.raises(ValueError, match="tolerance must be positive"):
        MaskPolicy(tolerance=-0.1)
    with pytest.raises(ValueError, match="min_pixels must be at least 1"):
        MaskPolicy(min_pixels=0)
