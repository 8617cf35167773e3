"""``check_observations``: invalid observations are named by sample, view and field before the loop
runs; invalid depth inside the mask is masked out and counted (against a per-pixel reference), or
refused."""

import logging
import math
import re
from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from torch.utils.data import default_collate

from benchmarks.synthetic_scene import build_networks, synthetic_scene
from datamodules.trajectories import TrajectoryDataModule
from estimation.loop import Views, estimate_shape_and_pose
from estimation.observation_checks import (
    ObservationPolicy,
    ObservationReport,
    check_batch,
    check_observations,
    sample_labels,
)

B, K, H, W = 2, 3, 6, 7
NAMES = ["chair/a (instance 4, trajectory 0)", "chair/b (instance 9, trajectory 1)"]


def make_views(dtype=torch.float32) -> Views:
    """Sample 1's view 2 is padded. Masks: a different rectangle per view; depth 1.5–2.5 inside, 0
    outside."""
    rng = np.random.default_rng(0)
    mask = np.zeros((B, K, H, W), dtype=bool)
    for b in range(B):
        for k in range(K):
            mask[b, k, 1 + k % 2 : 5, 1 + b : 6 - k] = True
    depth = np.where(mask, 1.5 + rng.random((B, K, H, W)), 0.0)
    intrinsics = np.tile(
        np.array([[9.0, 0.2, 3.1], [0.0, 8.0, 2.4], [0.0, 0.0, 1.0]]), (B, K, 1, 1)
    )
    pose = np.tile(np.eye(4), (B, K, 1, 1))
    pose[:, :, :3, :3] = Rotation.random(B * K, random_state=3).as_matrix().reshape(B, K, 3, 3)
    pose[:, :, :3, 3] = rng.normal(size=(B, K, 3))
    valid = np.ones((B, K), dtype=bool)
    valid[1, 2] = False
    return Views(
        torch.tensor(depth, dtype=dtype),
        torch.from_numpy(mask),
        torch.tensor(intrinsics, dtype=dtype),
        torch.tensor(pose, dtype=dtype),
        torch.from_numpy(valid),
    )


def problems(error: pytest.ExceptionInfo) -> list[str]:
    """The ``sample …, view …, field …`` lines of a check's error."""
    return [line.strip() for line in str(error.value).splitlines()[1:]]


def test_clean_observations_are_returned_as_they_are():
    views = make_views()
    checked, report = check_observations(views, NAMES)
    assert checked is views
    assert report == ObservationReport(views_checked=5)
    # float64, and rotations with float32-level noise, pass too
    noisy = make_views(torch.float64)
    noisy.cam_to_world[..., :3, :3] += 1e-6 * torch.randn(B, K, 3, 3, dtype=torch.float64)
    assert check_observations(noisy)[0] is noisy


def test_invalid_depth_inside_the_mask_is_masked_out_and_counted_like_a_per_pixel_reference(caplog):
    views = make_views()
    depth = views.depth
    # (b, k, v, u): value — inside the masks, outside them, and in the padded view (never touched)
    edits = {
        (0, 0, 2, 2): math.nan,
        (0, 0, 3, 4): -math.inf,
        (0, 0, 4, 3): 0.0,
        (0, 1, 2, 3): -0.5,
        (1, 0, 3, 3): math.inf,
        (0, 2, 0, 0): math.nan,
        (1, 1, 5, 6): -math.inf,
        (1, 2, 2, 3): math.nan,
        (1, 2, 0, 0): math.nan,
    }
    for index, value in edits.items():
        depth[index] = value
    expected_mask = views.mask.clone()
    expected_depth = depth.clone()
    counts = dict(nonfinite=0, nonpositive=0, outside=0)
    cleaned_views = set()
    for b in range(B):
        for k in range(K):
            if not views.valid[b, k]:
                continue
            for v in range(H):
                for u in range(W):
                    d, inside = float(depth[b, k, v, u]), bool(views.mask[b, k, v, u])
                    if inside and not (math.isfinite(d) and d > 0):
                        counts["nonfinite" if not math.isfinite(d) else "nonpositive"] += 1
                        expected_mask[b, k, v, u], expected_depth[b, k, v, u] = False, 0.0
                        cleaned_views.add((b, k))
                    elif not inside and not math.isfinite(d):
                        counts["outside"] += 1
                        expected_depth[b, k, v, u] = 0.0
                        cleaned_views.add((b, k))
    # the reference sees what the edits made
    assert counts == dict(nonfinite=3, nonpositive=2, outside=2)
    with caplog.at_level(logging.WARNING, logger="estimation.observation_checks"):
        checked, report = check_observations(views, NAMES)
    assert report == ObservationReport(
        5, len(cleaned_views), counts["nonfinite"], counts["nonpositive"], counts["outside"]
    )
    assert torch.equal(checked.mask, expected_mask)
    # padded NaNs stay
    assert torch.equal(checked.depth.nan_to_num(7.0), expected_depth.nan_to_num(7.0))
    assert torch.isnan(checked.depth[1, 2, 2, 3]) and checked.mask[1, 2].equal(views.mask[1, 2])
    assert checked.intrinsics is views.intrinsics and checked.cam_to_world is views.cam_to_world
    assert (
        "sample 'chair/a (instance 4, trajectory 0)', view 0: depth 2 NaN/inf and 1 ≤ 0"
        in caplog.text
    )
    assert "3 mask pixels with NaN/inf depth and 2 with depth ≤ 0" in caplog.text
    assert report.as_dict()["depth_nonpositive_in_mask"] == 2


def test_a_view_with_more_than_the_allowed_fraction_of_invalid_depth_is_refused():
    views = make_views()
    pixels = views.mask[0, 1].nonzero().tolist()
    assert len(pixels) == 12
    for v, u in pixels[:6]:  # exactly half: cleaned
        views.depth[0, 1, v, u] = math.nan if v % 2 else 0.0
    odd = sum(v % 2 for v, _ in pixels[:6])
    report = check_observations(views, NAMES)[1]
    assert (
        report.depth_nonfinite_in_mask,
        report.depth_nonpositive_in_mask,
        report.views_cleaned,
    ) == (odd, 6 - odd, 1)
    v, u = pixels[6]
    views.depth[0, 1, v, u] = -1.0  # 7 of 12: refused
    with pytest.raises(ValueError) as caught:
        check_observations(views, NAMES)
    (line,) = problems(caught)
    assert line.startswith("sample 'chair/a (instance 4, trajectory 0)', view 1, field 'depth'")
    assert "7 of 12 mask pixels" in line and "max_invalid_depth_fraction 0.5" in line
    assert (
        check_observations(views, NAMES, ObservationPolicy(max_invalid_depth_fraction=0.6))[
            1
        ].views_cleaned
        == 1
    )


def test_an_empty_mask_of_a_valid_view_is_refused_before_any_iteration_but_a_padded_one_is_not():
    views = make_views()
    views.mask[1, 2] = False  # padded
    check_observations(views, NAMES)
    views.mask[0, 2] = False  # the last view: active only from iteration 4 on
    with pytest.raises(ValueError) as caught:
        check_observations(views, NAMES)
    assert problems(caught) == [
        "sample 'chair/a (instance 4, trajectory 0)', view 2, field 'mask': is empty in a valid "
        "view (the loop crops every view to its mask's box)"
    ]
    assert (
        check_observations(views, NAMES, ObservationPolicy(require_mask=False))[1].views_checked
        == 5
    )
    # emptied by the cleaning, with a policy that allows any fraction
    views = make_views()
    views.depth[1, 1][views.mask[1, 1]] = math.nan
    with pytest.raises(ValueError, match="sample 1, view 1, field 'mask': is empty once"):
        check_observations(views, policy=ObservationPolicy(max_invalid_depth_fraction=1.0))


@pytest.mark.parametrize(
    "edit, field, says",
    [
        (
            lambda v: v.intrinsics[0, 1, 0].__setitem__(2, math.nan),
            "intrinsics",
            "contains NaN or inf",
        ),
        (
            lambda v: v.intrinsics[0, 1].__setitem__((0, 0), 0.0),
            "intrinsics",
            "is not a pinhole matrix",
        ),
        (
            lambda v: v.intrinsics[0, 1].__setitem__((1, 1), -8.0),
            "intrinsics",
            "is not a pinhole matrix",
        ),
        (
            lambda v: v.intrinsics[0, 1].__setitem__((2, 2), 2.0),
            "intrinsics",
            "is not a pinhole matrix",
        ),
        (
            lambda v: v.intrinsics[0, 1].__setitem__((1, 0), 0.5),
            "intrinsics",
            "is not a pinhole matrix",
        ),
        (
            lambda v: v.cam_to_world[0, 1].__setitem__((1, 3), math.inf),
            "cam_to_world",
            "contains NaN or inf",
        ),
        (
            lambda v: v.cam_to_world[0, 1].__setitem__((3, 2), 1.0),
            "cam_to_world",
            "last row is not [0, 0, 0, 1]",
        ),
        (
            lambda v: v.cam_to_world[0, 1, :3, :3].mul_(1.01),
            "cam_to_world",
            "rotation part is not orthonormal",
        ),
        (
            lambda v: v.cam_to_world[0, 1, :3, 2].neg_(),
            "cam_to_world",
            "rotation part is a reflection",
        ),
    ],
)
def test_bad_cameras_are_refused_naming_sample_view_and_field(edit, field, says):
    views = make_views()
    edit(views)
    with pytest.raises(ValueError) as caught:
        check_observations(views, NAMES)
    (line,) = problems(caught)
    assert line.startswith(
        f"sample 'chair/a (instance 4, trajectory 0)', view 1, field {field!r}: {says}"
    )


def test_bad_cameras_of_padded_views_are_not_checked():
    views = make_views()
    views.intrinsics[1, 2] = math.nan
    views.cam_to_world[1, 2] = 0.0
    views.depth[1, 2] = -math.inf
    checked, report = check_observations(views, NAMES)
    assert checked is views and report.views_checked == 5


def test_every_problem_of_a_batch_is_listed_together():
    views = make_views()
    views.cam_to_world[1, 0, 0, 0] = math.nan
    views.intrinsics[0, 2, 0, 0] = -1.0
    views.mask[1, 1] = False
    with pytest.raises(ValueError, match="before the estimation loop") as caught:
        check_observations(views, NAMES)
    found = [
        re.match(r"sample '([^']*)', view (\d), field '(\w+)'", line).groups()
        for line in problems(caught)
    ]
    assert found == [
        (NAMES[0], "2", "intrinsics"),
        (NAMES[1], "0", "cam_to_world"),
        (NAMES[1], "1", "mask"),
    ]


def test_wrong_shapes_and_types_name_the_field_and_the_expected_shape():
    views = make_views()
    cases = [
        (
            replace(views, intrinsics=views.intrinsics[..., :2]),
            r"'intrinsics' must have shape \(B, K, 3, 3\) = "
            r"\(2, 3, 3, 3\).*got \(2, 3, 3, 2\)",
        ),
        (
            replace(views, cam_to_world=views.cam_to_world[:, :2]),
            r"'cam_to_world' must have shape \(B, K, 4, 4\)",
        ),
        (
            replace(views, mask=views.mask[..., 1:]),
            r"'mask' must have shape \(B, K, H, W\) = \(2, 3, 6, 7\)",
        ),
        (
            replace(views, valid=views.valid[:, None]),
            r"'valid' must have shape \(B, K\) = \(2, 3\)",
        ),
        (replace(views, depth=views.depth[0]), r"'depth' must be a floating \(B, K, H, W\) tensor"),
        (replace(views, mask=views.mask.float()), r"'mask' must be bool"),
        (
            replace(views, cam_to_world=views.cam_to_world.long()),
            r"'cam_to_world' must be floating",
        ),
    ]
    for bad, message in cases:
        with pytest.raises(ValueError, match=message):
            check_observations(bad, NAMES)
    with pytest.raises(ValueError, match="3 names for a batch of B = 2"):
        check_observations(views, NAMES + ["extra"])
    views.valid[0] = False
    with pytest.raises(ValueError, match="sample 'chair/a .*', field 'valid': no valid view"):
        check_observations(views, NAMES)


def test_sample_labels_name_key_instance_and_trajectory():
    batch = {
        "depth": torch.zeros(2, 1, 1, 1),
        "key": ["procedural/chair/00003/seed0", "shapenet/03001627/abc"],
        "instance": torch.tensor([3, 7]),
        "trajectory": torch.tensor([0, 5]),
    }
    assert sample_labels(batch) == [
        "procedural/chair/00003/seed0 (instance 3, trajectory 0)",
        "shapenet/03001627/abc (instance 7, trajectory 5)",
    ]
    assert sample_labels(
        {
            "depth": torch.zeros(2, 4, 4),
            "instance": torch.tensor([1, 2]),
            "view": torch.tensor([0, 9]),
        }
    ) == ["sample 0 (instance 1, view 0)", "sample 1 (instance 2, view 9)"]


def test_rendered_trajectories_pass_unchanged():
    data = TrajectoryDataModule(
        num_procedural=12,
        image_size=32,
        views_per_trajectory=2,
        val_trajectories_per_instance=1,
        batch_size=2,
    )
    data.setup("fit")
    batch = default_collate([data.val_set[0], data.val_set[1]])
    views = Views(
        batch["depth"],
        batch["mask"],
        batch["intrinsics"],
        batch["cam_to_world"],
        torch.ones(2, 2, dtype=torch.bool),
    )
    checked, report = check_observations(views, sample_labels(batch))
    assert checked is views and report == ObservationReport(views_checked=4)


def test_the_loop_runs_on_cleaned_views_and_a_late_empty_view_is_caught_up_front():
    torch.manual_seed(0)
    network, deepddf = build_networks("tiny", torch.device("cpu"))
    scene = synthetic_scene(deepddf, views=3, size=24, batch=1)
    views = Views(
        *(
            t.clone()
            for t in (
                scene.views.depth,
                scene.views.mask,
                scene.views.intrinsics,
                scene.views.cam_to_world,
                scene.views.valid,
            )
        )
    )
    views.depth[0, 0][views.mask[0, 0]] = torch.where(
        torch.arange(int(views.mask[0, 0].sum())) % 5 == 0,
        math.nan,
        views.depth[0, 0][views.mask[0, 0]],
    )
    cleaned, report = check_observations(views, ["scene"])
    assert report.depth_nonfinite_in_mask == math.ceil(int(views.mask[0, 0].sum()) / 5)
    with torch.inference_mode():
        result = estimate_shape_and_pose(
            network, deepddf, cleaned, scene.initial, iterations=1, crop_size=16
        )
    assert all(torch.isfinite(t).all() for t in result.estimates[-1].as_tuple())
    views.mask[0, 2] = False  # the third view: the loop would meet it at iteration 4
    with torch.inference_mode():
        # no error yet
        estimate_shape_and_pose(network, deepddf, views, scene.initial, iterations=1, crop_size=16)
    with pytest.raises(ValueError, match="sample 'scene', view 2, field 'mask'"):
        check_observations(views, ["scene"])


def test_check_batch_cleans_deepddf_single_views_and_trajectories_in_their_own_layout():
    views = make_views()
    views.depth[0, 1, 2, 2] = math.nan
    trajectories = {
        "depth": views.depth,
        "mask": views.mask,
        "intrinsics": views.intrinsics,
        "cam_to_world": views.cam_to_world,
        "view_valid": views.valid,
        "key": ["a", "b"],
        "instance": torch.tensor([4, 9]),
    }
    cleaned, report = check_batch(trajectories)
    assert (
        report.depth_nonfinite_in_mask == 1
        and cleaned is not trajectories
        and cleaned["key"] == ["a", "b"]
    )
    assert cleaned["depth"][0, 1, 2, 2] == 0 and not cleaned["mask"][0, 1, 2, 2]
    assert int(cleaned["mask"].sum()) == int(views.mask.sum()) - 1
    # DeepDDF: (B, H, W) single views; an empty mask is a valid target with require_mask=False
    single = {
        "depth": views.depth[:, 0].clone(),
        "mask": views.mask[:, 0].clone(),
        "intrinsics": views.intrinsics[:, 0],
        "cam_to_world": views.cam_to_world[:, 0],
        "normals": torch.zeros(B, H, W, 3),
        "instance": torch.tensor([3, 5]),
        "view": torch.tensor([0, 7]),
    }
    single["mask"][1] = False
    with pytest.raises(
        ValueError, match=r"sample 'sample 1 \(instance 5, view 7\)', view 0, field 'mask'"
    ):
        check_batch(single)
    policy = ObservationPolicy(require_mask=False)
    assert check_batch(single, policy)[0] is single
    single["depth"][0, 3, 3] = -math.inf
    cleaned, report = check_batch(single, policy)
    assert (
        cleaned["depth"].shape == (B, H, W)
        and cleaned["depth"][0, 3, 3] == 0
        and not cleaned["mask"][0, 3, 3]
    )
    assert cleaned["normals"] is single["normals"] and report.views_checked == 2
