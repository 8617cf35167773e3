"""``prepare_step`` against a naive per-pixel reference: observed and rendered surface maps (or
depth), their difference and XOR mask, the crop to the observed mask's box, the viewing condition
and zero inactive views.

DeepDDF is a stand-in whose shape is a sphere of radius ``latent[0]`` about the object origin, so
the rendering at the estimate is an ellipsoid in the world that the reference intersects in closed
form (``|o + t A d|² = r²`` in the object frame), independently of the renderer's entry-point
mechanics. The observed images are irregular, non-square, off-centre masks with arbitrary depths on
a non-square image with fx ≠ fy and an off-centre principal point, so swapping u and v, or the
frames, shows.
"""

from contextlib import contextmanager
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from estimation.guards import SCALE_LIMITS, bounds_of_views, guarded
from estimation.loop import Views, active_views, estimate_shape_and_pose, prepare_step
from geometry.cameras import look_at
from networks.deepddf import DeepDDF
from networks.deepddf_config import DeepDDFConfig
from networks.estimate import Estimate, Update
from networks.transposer import TransPoserOutput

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
    surface_radius=0.55,
)
HEIGHT, WIDTH, CROP = 24, 32, 9
K = np.array([[30.0, 0.0, 14.2], [0.0, 27.0, 12.6], [0.0, 0.0, 1.0]])
RADII = (0.35, 0.45)  # the stand-in's sphere radius per trajectory (its latent[0])
# observed masks: (rows, columns) rectangles, inclusive, different per view and non-square
RECTANGLES = {
    (0, 0): ((4, 13), (9, 25)),
    (0, 1): ((11, 18), (4, 17)),
    (1, 0): ((2, 21), (13, 27)),
    (0, 2): ((5, 15), (6, 20)),
    (1, 1): ((3, 12), (10, 27)),
    (1, 2): ((9, 20), (2, 14)),
}
ACTIVE = np.array([[True, True, False], [True, False, False]])


class SphereDDF(DeepDDF):
    """Inverse distance from the unit-sphere entry point to the sphere of radius ``latent[0]`` (0: a
    miss)."""

    def forward(self, latent, entry, direction, grid=None):
        radius = latent[:, None, 0]
        b = (entry * direction).sum(-1)
        disc = b * b - ((entry * entry).sum(-1) - radius**2)
        t = -b - disc.clamp_min(0).sqrt()
        return torch.where(disc > 0, 1.0 / t, torch.zeros_like(t))


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(0)
    rotation = Rotation.random(2, random_state=4).as_matrix()
    scale = np.array([[0.9, 1.2, 0.8], [1.1, 0.85, 1.0]])
    translation = np.array([[0.15, -0.1, 2.4], [-0.2, 0.1, 2.8]])
    cam_to_world = np.tile(np.eye(4), (2, 3, 1, 1))
    for b in range(2):
        for k in (1, 2):  # view 0 is the world frame (the first camera)
            eye = translation[b] + np.array([1.2 * k - 1.0, 0.3 * k, -2.2])
            # the object off the image centre
            target = translation[b] + np.array([0.2, -0.15 * k, 0.0])
            cam_to_world[b, k] = look_at(torch.from_numpy(eye), torch.from_numpy(target)).numpy()
    depth = np.zeros((2, 3, HEIGHT, WIDTH))
    mask = np.zeros((2, 3, HEIGHT, WIDTH), dtype=bool)
    for (b, k), ((v0, v1), (u0, u1)) in RECTANGLES.items():
        inside = rng.random((v1 - v0 + 1, u1 - u0 + 1)) < 0.8
        inside[0, 1] = inside[-1, 2] = inside[3, 0] = inside[2, -1] = (
            True  # the box is the rectangle
        )
        mask[b, k, v0 : v1 + 1, u0 : u1 + 1] = inside
        depth[b, k][mask[b, k]] = 2.0 + rng.random(mask[b, k].sum())
    # one masked pixel without a measurement (depth 0): no surface point there
    mask[0, 0, 6, 12], depth[0, 0, 6, 12] = True, 0.0
    latent = np.array([[RADII[0], 0.3, -0.2, 0.1], [RADII[1], -0.4, 0.5, 0.0]])
    return dict(
        rotation=rotation,
        scale=scale,
        translation=translation,
        cam_to_world=cam_to_world,
        depth=depth,
        mask=mask,
        latent=latent,
    )


def torch_inputs(scene, dtype=torch.float64):
    def t(name):
        return torch.tensor(scene[name], dtype=dtype)

    views = Views(
        t("depth"),
        torch.from_numpy(scene["mask"]),
        torch.tensor(K, dtype=dtype).expand(2, 3, 3, 3),
        t("cam_to_world"),
        torch.ones(2, 3, dtype=torch.bool),
    )
    estimate = Estimate.from_pose(t("rotation"), t("scale"), t("translation"), t("latent"))
    return views, estimate


# ------------------------------------------------------------------------------------------ the
# reference


def world_to_object(scene, b):
    """4x4 ``T_obj_world`` = the inverse of ``x_world = R (s ⊙ x_obj) + p``, by numpy."""
    matrix = np.eye(4)
    matrix[:3, :3] = scene["rotation"][b] * scene["scale"][b][None, :]
    matrix[:3, 3] = scene["translation"][b]
    return np.linalg.inv(matrix)


def reference_images(scene, b, k):
    """Per-pixel loop: (observed points, observed valid, observed depth, predicted points, predicted
    valid, predicted depth) in the object frame of the estimate."""
    obj_from_cam = world_to_object(scene, b) @ scene["cam_to_world"][b, k]
    radius = scene["latent"][b, 0]
    obs, obs_valid = np.zeros((HEIGHT, WIDTH, 3)), np.zeros((HEIGHT, WIDTH), dtype=bool)
    pred, pred_valid = np.zeros((HEIGHT, WIDTH, 3)), np.zeros((HEIGHT, WIDTH), dtype=bool)
    pred_depth = np.zeros((HEIGHT, WIDTH))
    for v in range(HEIGHT):
        for u in range(WIDTH):
            ray = np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0])  # z = 1
            z = scene["depth"][b, k, v, u]
            if scene["mask"][b, k, v, u] and z > 0:
                obs[v, u] = (obj_from_cam @ np.append(z * ray, 1.0))[:3]
                obs_valid[v, u] = True
            # the ellipsoid: |o + z A ray|² = r² in the object frame, z the z-depth along the ray
            origin, step = obj_from_cam[:3, 3], obj_from_cam[:3, :3] @ ray
            a, half_b, c = step @ step, origin @ step, origin @ origin - radius**2
            disc = half_b**2 - a * c
            if disc > 0:
                depth = (-half_b - np.sqrt(disc)) / a
                pred[v, u], pred_valid[v, u], pred_depth[v, u] = origin + depth * step, True, depth
    return obs, obs_valid, scene["depth"][b, k], pred, pred_valid, pred_depth


def naive_box(mask):
    rows, columns = np.nonzero(mask)
    return columns.min() - 0.5, rows.min() - 0.5, columns.max() + 0.5, rows.max() + 0.5


def naive_crop(image, box, size):
    """(H, W, C) image → (size, size, C): bilinear at u = u0 + j (u1 − u0) / (size − 1), same for v;
    zero outside."""
    u0, v0, u1, v1 = box
    out = np.zeros((size, size, image.shape[-1]))
    for i in range(size):
        for j in range(size):
            u, v = u0 + j * (u1 - u0) / (size - 1), v0 + i * (v1 - v0) / (size - 1)
            uf, vf = int(np.floor(u)), int(np.floor(v))
            for du, wu in ((0, 1 - (u - uf)), (1, u - uf)):
                for dv, wv in ((0, 1 - (v - vf)), (1, v - vf)):
                    if 0 <= vf + dv < image.shape[0] and 0 <= uf + du < image.shape[1]:
                        out[i, j] += wu * wv * image[vf + dv, uf + du]
    return out.transpose(2, 0, 1)


def with_mask(values, valid):
    return np.concatenate(
        [values.reshape(HEIGHT, WIDTH, -1), valid[..., None].astype(float)], axis=-1
    )


def reference_condition(scene, b, k, box):
    """Camera centre diag(1/s) Rᵀ (c − p), camera-frame unit ray through the box centre, diagonal
    ratio."""
    centre = scene["cam_to_world"][b, k][:3, 3]
    position = scene["rotation"][b].T @ (centre - scene["translation"][b]) / scene["scale"][b]
    u0, v0, u1, v1 = box
    ray = np.array([((u0 + u1) / 2 - K[0, 2]) / K[0, 0], ((v0 + v1) / 2 - K[1, 2]) / K[1, 1], 1.0])
    ratio = np.hypot(HEIGHT, WIDTH) / np.hypot(u1 - u0, v1 - v0)
    return np.concatenate([position, ray / np.linalg.norm(ray), [ratio]])


@pytest.fixture(scope="module")
def stand_in():
    return SphereDDF(CONFIG).double().eval()


def test_the_reference_scene_is_informative(scene):
    """The masks overlap only partly, so observed, predicted, difference and XOR all differ (else a
    swap or a sign could not show)."""
    for b, k in RECTANGLES:
        if not ACTIVE[b, k]:
            continue
        _, obs_valid, _, _, pred_valid, _ = reference_images(scene, b, k)
        assert pred_valid.sum() > 20 and (obs_valid & pred_valid).sum() > 5
        assert (obs_valid & ~pred_valid).sum() > 5 and (pred_valid & ~obs_valid).sum() > 5
        u0, v0, u1, v1 = naive_box(scene["mask"][b, k])
        assert abs((u1 - u0) - (v1 - v0)) >= 5  # non-square box


@pytest.mark.parametrize("use_nocs", [True, False])
def test_inputs_match_the_naive_reference(scene, stand_in, use_nocs):
    views, estimate = torch_inputs(scene)
    inputs = prepare_step(
        stand_in, estimate, views, torch.from_numpy(ACTIVE), CROP, use_nocs=use_nocs
    )
    channels = 4 if use_nocs else 2
    for name in ("observed", "predicted", "difference"):
        assert getattr(inputs, name).shape == (2, 3, channels, CROP, CROP)
    assert inputs.condition.shape == (2, 3, 7)
    assert torch.equal(inputs.view_mask, torch.from_numpy(ACTIVE))
    for b in range(2):
        for k in range(3):
            if not ACTIVE[b, k]:
                continue
            obs, obs_valid, obs_depth, pred, pred_valid, pred_depth = reference_images(scene, b, k)
            if use_nocs:
                full = [
                    with_mask(obs, obs_valid),
                    with_mask(pred, pred_valid),
                    with_mask(obs - pred, obs_valid ^ pred_valid),
                ]
            else:  # the observed mask (not depth > 0) in the w/o-NOCS images
                observed_mask = scene["mask"][b, k]
                full = [
                    with_mask(obs_depth, observed_mask),
                    with_mask(pred_depth, pred_valid),
                    with_mask(obs_depth - pred_depth, observed_mask ^ pred_valid),
                ]
            box = naive_box(scene["mask"][b, k])  # the OBSERVED mask's box
            for name, image in zip(("observed", "predicted", "difference"), full, strict=True):
                expected = torch.from_numpy(naive_crop(image, box, CROP))
                torch.testing.assert_close(
                    getattr(inputs, name)[b, k],
                    expected,
                    rtol=0,
                    atol=1e-9,
                    msg=f"{name} of view ({b}, {k})",
                )
            torch.testing.assert_close(
                inputs.condition[b, k],
                torch.from_numpy(reference_condition(scene, b, k, box)),
                rtol=0,
                atol=1e-9,
            )


def test_difference_is_observed_minus_predicted_where_both_are_valid(scene, stand_in):
    """Sign check without the crop: a tiny box (a 3x3 observed mask inside the rendered silhouette)
    and a crop of 3 samples it at pixel edges; the depth difference is observed − rendered, the XOR
    0 inside."""
    scene = dict(scene)
    mask = np.zeros_like(scene["mask"])
    _, _, _, _, pred_valid, pred_depth = reference_images(scene, 0, 0)
    rows, columns = np.nonzero(pred_valid)
    v, u = int(np.median(rows)), int(np.median(columns))
    mask[:, :, v - 1 : v + 2, u - 1 : u + 2] = True
    depth = np.where(mask, 0.5, 0.0)  # in front of the rendered surface: observed − rendered < 0
    views, estimate = torch_inputs({**scene, "mask": mask, "depth": depth})
    active = torch.zeros(2, 3, dtype=torch.bool)
    active[0, 0] = True
    inputs = prepare_step(stand_in, estimate, views, active, 3, use_nocs=False)
    centre = inputs.difference[0, 0, :, 1, 1]  # the centre pixel (v, u) itself
    torch.testing.assert_close(
        centre, torch.tensor([0.5 - pred_depth[v, u], 0.0], dtype=torch.float64)
    )
    assert centre[0] < -1.0
    nocs = prepare_step(stand_in, estimate, views, active, 3, use_nocs=True)
    obs, _, _, pred, _, _ = reference_images({**scene, "mask": mask, "depth": depth}, 0, 0)
    torch.testing.assert_close(
        nocs.difference[0, 0, :, 1, 1], torch.from_numpy(np.append(obs[v, u] - pred[v, u], 0.0))
    )


def test_inactive_views_are_zero_and_never_rendered(scene, stand_in):
    """Inactive views get all-zero images and condition; their (here empty) masks are never looked
    at."""
    scene = dict(scene)
    mask = scene["mask"].copy()
    mask[0, 2] = mask[1, 1] = mask[1, 2] = False  # mask_box would refuse these
    views, estimate = torch_inputs({**scene, "mask": mask})
    for use_nocs in (True, False):
        inputs = prepare_step(
            stand_in, estimate, views, torch.from_numpy(ACTIVE), CROP, use_nocs=use_nocs
        )
        inactive = torch.from_numpy(~ACTIVE)
        for images in (inputs.observed, inputs.predicted, inputs.difference, inputs.condition):
            assert (images[inactive] == 0).all()
            assert (images[~inactive].flatten(1).abs().amax(1) > 0).all()


def test_each_trajectory_is_rendered_with_its_own_latent(scene, stand_in):
    """Swapping the two trajectories' latents changes the predicted images (the per-view latent
    indexing)."""
    views, estimate = torch_inputs(scene)
    active = torch.from_numpy(ACTIVE)
    inputs = prepare_step(stand_in, estimate, views, active, CROP)
    assert inputs.observed.shape[2] == 4  # surface maps + mask by default
    swapped = prepare_step(stand_in, replace(estimate, z=estimate.z.flip(0)), views, active, CROP)
    assert not torch.allclose(inputs.predicted[active], swapped.predicted[active])
    torch.testing.assert_close(inputs.observed, swapped.observed)


def recording_sections():
    events = []

    @contextmanager
    def sections(name):
        events.append(("enter", name))
        yield
        events.append(("exit", name))

    return sections, events


def test_rendering_runs_inside_its_section(scene, stand_in):
    views, estimate = torch_inputs(scene)
    sections, events = recording_sections()
    prepare_step(stand_in, estimate, views, torch.from_numpy(ACTIVE), CROP, sections=sections)
    assert events == [("enter", "rendering"), ("exit", "rendering")]


@pytest.mark.parametrize("name", ["p", "d_g", "d_r", "s", "z"])
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_the_guard_names_the_non_finite_parameter(name, bad):
    estimate = Estimate(
        p=torch.zeros(2, 3),
        d_g=torch.tensor([[0.0, 1, 0]] * 2),
        d_r=torch.tensor([[1.0, 0, 0]] * 2),
        s=torch.ones(2, 3),
        z=torch.zeros(2, 4),
    )
    assert torch.equal(guarded(estimate, 7).s, estimate.s)
    getattr(estimate, name)[1, 0] = bad
    with pytest.raises(
        FloatingPointError, match=rf"^iteration 7: the estimate's {name} is not finite$"
    ):
        guarded(estimate, 7)


# --------------------------------------------------------------------------------------- the loop
# around it


class StubNetwork(torch.nn.Module):
    """Returns a fixed update (times a parameter, so that gradients can flow), records what it is
    given."""

    def __init__(self, update, use_nocs=True):
        super().__init__()
        self.config = SimpleNamespace(use_nocs=use_nocs)
        self.gain = torch.nn.Parameter(torch.ones((), dtype=torch.float64))
        self.update, self.calls = update, []

    def forward(
        self,
        observed,
        predicted,
        difference,
        condition,
        view_mask,
        estimate,
        previous_query_inputs=None,
        previous_mask=None,
    ):
        t = len(self.calls)
        batch, count = view_mask.shape
        update = Update(
            *(
                value * self.gain if name != "s" else value**self.gain
                for name, value in zip("p g r s z".split(), self.update.as_tuple(), strict=True)
            )
        )
        output = TransPoserOutput(
            update,
            self.gain * torch.full((batch, count, 5), float(t), dtype=torch.float64),
            self.gain * torch.full((batch, 1, count), float(t + 1), dtype=torch.float64),
        )
        self.calls.append(
            dict(
                observed=observed,
                predicted=predicted,
                difference=difference,
                condition=condition,
                view_mask=view_mask.clone(),
                estimate=estimate,
                previous_query_inputs=previous_query_inputs,
                previous_mask=previous_mask,
                output=output,
            )
        )
        return output


def naive_rotation(d_g, d_r):
    y = d_g / np.linalg.norm(d_g)
    x = d_r - (d_r @ y) * y
    x = x / np.linalg.norm(x)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def naive_step(state, update):
    """Supplement B.1's rules with the object-frame updates, then the scale guard, for one
    trajectory."""
    p, d_g, d_r, s, z = state
    du = [np.asarray(value, dtype=float) for value in update]
    rotation = naive_rotation(d_g, d_r)
    d_g_new = d_g + rotation @ du[1]
    d_r_new = d_r + rotation @ du[2]
    return (
        p + rotation @ (s * du[0]),
        d_g_new / np.linalg.norm(d_g_new),
        d_r_new / np.linalg.norm(d_r_new),
        np.clip(s * du[3], *SCALE_LIMITS),
        z + du[4],
    )


def loop_update():
    return Update(
        p=torch.tensor([[0.02, -0.01, 0.03], [-0.02, 0.01, 0.0]], dtype=torch.float64),
        d_g=torch.tensor([[0.05, 0.0, -0.02], [0.0, 0.03, 0.04]], dtype=torch.float64),
        d_r=torch.tensor([[0.0, 0.04, 0.01], [-0.03, 0.0, 0.02]], dtype=torch.float64),
        s=torch.tensor([[1.05, 2.5, 0.97], [0.95, 1.02, 0.45]], dtype=torch.float64),
        z=torch.tensor([[0.0, 0.1, 0.0, -0.1], [0.0, 0.0, 0.2, 0.0]], dtype=torch.float64),
    )


@pytest.mark.parametrize("use_nocs", [True, False])
def test_the_loop_applies_each_update_to_the_current_estimate(scene, stand_in, use_nocs):
    """Five iterations, a view every 2 (a padded third view in trajectory 1): the estimates follow
    B.1's rules from the initial one (the scale guard binds in both directions), each step sees the
    views active at t and the current estimate, the previous step's query inputs (detached) and
    mask."""
    views, initial = torch_inputs(scene)
    views = replace(views, valid=torch.tensor([[True, True, True], [True, True, False]]))
    network = StubNetwork(loop_update(), use_nocs)
    seen = []
    sections, events = recording_sections()
    result = estimate_shape_and_pose(
        network,
        stand_in,
        views,
        initial,
        iterations=5,
        views_every=2,
        crop_size=CROP,
        on_iteration=lambda t, e: seen.append((t, e)),
        sections=sections,
    )
    assert len(result.estimates) == 6 and len(result.attention) == 5
    for name in ("p", "d_g", "d_r", "s", "z"):
        assert torch.equal(getattr(result.estimates[0], name), getattr(initial, name))
    states = [[value[b].numpy() for value in initial.as_tuple()] for b in range(2)]
    update = [[value[b].numpy() for value in loop_update().as_tuple()] for b in range(2)]
    for t in range(5):
        states = [naive_step(states[b], update[b]) for b in range(2)]
        for b in range(2):
            for name, expected in zip(("p", "d_g", "d_r", "s", "z"), states[b], strict=True):
                torch.testing.assert_close(
                    getattr(result.estimates[t + 1], name)[b],
                    torch.from_numpy(expected),
                    msg=f"{name} after step {t}",
                )
                assert not getattr(result.estimates[t + 1], name).requires_grad
    # the guard binds from step 4 on: 1.2 · 2.5⁴ > 20, 1.0 · 0.45⁴ < 0.05 (and not before)
    assert (
        result.estimates[3].s[0, 1] < SCALE_LIMITS[1]
        and result.estimates[3].s[1, 2] > SCALE_LIMITS[0]
    )
    assert (
        result.estimates[4].s[0, 1] == SCALE_LIMITS[1]
        and result.estimates[4].s[1, 2] == SCALE_LIMITS[0]
    )
    # on_iteration sees every step's estimate before it is detached
    assert [t for t, _ in seen] == list(range(5))
    for t, estimate in seen:
        assert estimate.p.requires_grad
        torch.testing.assert_close(estimate.p.detach(), result.estimates[t + 1].p)
    expected_active = (
        [[[True, False, False]] * 2] * 2
        + [[[True, True, False]] * 2] * 2
        + [[[True, True, True], [True, True, False]]]
    )
    channels = 4 if use_nocs else 2
    for t, call in enumerate(network.calls):
        assert call["view_mask"].tolist() == expected_active[t]
        assert (
            call["observed"].shape
            == call["predicted"].shape
            == call["difference"].shape
            == (2, 3, channels, CROP, CROP)
        )
        # the crop is linear: the difference's value channels are observed − predicted, in this
        # order
        values = slice(0, channels - 1)
        torch.testing.assert_close(
            call["difference"][:, :, values],
            call["observed"][:, :, values] - call["predicted"][:, :, values],
        )
        assert not torch.allclose(call["observed"], call["predicted"])
        assert call["estimate"] is result.estimates[t]
        # the condition's camera position is in the frame of the estimate the step starts from
        for b in range(2):
            state = [value[b].numpy() for value in result.estimates[t].as_tuple()]
            rotation = naive_rotation(state[1], state[2])
            centre = views.cam_to_world[b, 0, :3, 3].numpy()
            torch.testing.assert_close(
                call["condition"][b, 0, :3],
                torch.from_numpy(rotation.T @ (centre - state[0]) / state[3]),
            )
        if t == 0:
            assert call["previous_query_inputs"] is None and call["previous_mask"] is None
        else:
            previous = network.calls[t - 1]
            assert torch.equal(
                call["previous_query_inputs"], previous["output"].query_inputs.detach()
            )
            assert not call["previous_query_inputs"].requires_grad
            assert call["previous_mask"].tolist() == expected_active[t - 1]
        assert torch.equal(result.attention[t], call["output"].attention.detach())
        assert not result.attention[t].requires_grad
    assert result.inputs.view_mask.tolist() == expected_active[-1]
    assert result.inputs.observed.shape[2] == channels
    assert (
        events
        == [
            ("enter", "rendering"),
            ("exit", "rendering"),
            ("enter", "network"),
            ("exit", "network"),
        ]
        * 5
    )


def test_a_runaway_translation_is_kept_in_the_box_of_the_views_active_at_each_step(scene, stand_in):
    """Δp of several object sizes per step: after every step p is the rules' p clamped into the
    widened box of the views active at that step (one view, then two), and the rest of the estimate
    follows the rules."""
    views, initial = torch_inputs(scene)
    update = replace(
        loop_update(), p=torch.tensor([[3.0, -2.0, 5.0], [-4.0, 1.5, 2.0]], dtype=torch.float64)
    )
    result = estimate_shape_and_pose(
        StubNetwork(update), stand_in, views, initial, iterations=4, views_every=2, crop_size=CROP
    )
    states = [[value[b].numpy() for value in initial.as_tuple()] for b in range(2)]
    every_view = bounds_of_views(views.boxes, views.valid).numpy()
    bound_by_the_active_views = False
    for t in range(4):
        active = active_views(views, t, 2)
        bounds = bounds_of_views(views.boxes, active).numpy()
        for b in range(2):
            p, *rest = naive_step(states[b], [value[b].numpy() for value in update.as_tuple()])
            states[b] = [np.clip(p, *bounds[b]), *rest]
            bound_by_the_active_views |= not np.allclose(
                np.clip(p, *bounds[b]), np.clip(p, *every_view[b])
            )
            for name, expected in zip(("p", "d_g", "d_r", "s", "z"), states[b], strict=True):
                torch.testing.assert_close(
                    getattr(result.estimates[t + 1], name)[b],
                    torch.from_numpy(expected),
                    msg=f"{name} after step {t}",
                )
        # the guard binds
        assert np.any(
            np.isclose(result.estimates[t + 1].p.numpy(), bounds[:, 1])
            | np.isclose(result.estimates[t + 1].p.numpy(), bounds[:, 0])
        )
    assert bound_by_the_active_views


def test_the_loop_defaults_are_ten_iterations_a_view_every_two_and_128_crops(scene, stand_in):
    views, initial = torch_inputs(scene)
    zero = Update(
        p=torch.zeros(2, 3),
        d_g=torch.zeros(2, 3),
        d_r=torch.zeros(2, 3),
        s=torch.ones(2, 3),
        z=torch.zeros(2, 4),
    )
    network = StubNetwork(Update(*(value.double() for value in zero.as_tuple())))
    result = estimate_shape_and_pose(network, stand_in, views, initial)
    assert len(result.estimates) == 11
    assert [call["view_mask"][0].sum().item() for call in network.calls] == [
        1,
        1,
        2,
        2,
        3,
        3,
        3,
        3,
        3,
        3,
    ]
    assert result.inputs.observed.shape == (2, 3, 4, 128, 128)
    # the identity update keeps the estimate
    torch.testing.assert_close(result.estimates[-1].p, initial.p)


def test_the_loop_passes_on_missing_query_inputs_and_attention(scene, stand_in):
    """A network without a decoder returns no query inputs (and may return no attention): None is
    passed on."""
    views, initial = torch_inputs(scene)

    class NoTokens(StubNetwork):
        def forward(self, *args, **kwargs):
            output = super().forward(*args, **kwargs)
            return TransPoserOutput(output.update, None, None)

    network = NoTokens(loop_update())
    result = estimate_shape_and_pose(
        network, stand_in, views, initial, iterations=3, crop_size=CROP
    )
    assert result.attention == [None, None, None]
    assert all(call["previous_query_inputs"] is None for call in network.calls)
    assert network.calls[2]["previous_mask"].tolist() == network.calls[1]["view_mask"].tolist()


def test_a_diverging_step_is_named_by_its_iteration(scene, stand_in):
    views, initial = torch_inputs(scene)

    class Diverging(StubNetwork):
        def forward(self, *args, **kwargs):
            output = super().forward(*args, **kwargs)
            if len(self.calls) == 3:  # the third step, t = 2
                output.update.d_r[1, 0] = float("nan")
            return output

    with pytest.raises(
        FloatingPointError, match=r"^iteration 2: the estimate's d_r is not finite$"
    ):
        estimate_shape_and_pose(
            Diverging(loop_update()), stand_in, views, initial, iterations=4, crop_size=CROP
        )
