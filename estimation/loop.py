"""The estimation loop shared by training, validation, test, predict and the online estimator:
render → surface maps → tokens → update (main text "TransPoser", supplement B).

At iteration t the first ``min(1 + t // views_every, K)`` views are used (a view is added every 2
iterations: 10 iterations, 5 views in the paper). Each view's observed depth and DeepDDF's depth at
the current estimate become surface maps in the estimated object frame (divided by the estimated
scale), their difference carries the XOR of the two masks; all three are cropped to the observed
object's 2-D box and resampled to ``crop_size``² (:mod:`geometry.crops`), and the 7-D viewing
condition records the crop. The network returns an update; the new estimate is handed to
``on_iteration`` (training computes its loss and steps the optimiser there) and continues detached,
with this step's decoder-query inputs as the next step's queries (the learned momentum).

Sections: the optional ``sections`` argument of :func:`estimate_shape_and_pose` (and of
:func:`prepare_step` and :func:`render_views`) is a context-manager factory, called with a name from
:data:`SECTIONS` and entered around that part of each iteration, e.g.
``torch.profiler.record_function`` (named ranges in a profile) or a timer
(``benchmarks.transposer_speed``). Without it the loop enters nothing.

Shapes: B trajectories, K views, H W pixels, h = w = crop_size, Z latent size. Frames: world = the
first camera of each trajectory; ``cam_to_world`` (B, K, 4, 4) OpenCV.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from functools import cached_property

import torch

from estimation.guards import bounds_of_views, guarded, view_boxes
from estimation.latent_gradient import latent_descent_direction
from geometry.crops import crop_support, crop_to_boxes, mask_box
from geometry.surface_maps import surface_map, surface_map_difference
from geometry.transforms import invert_affine, sim3_matrix
from geometry.view_condition import view_condition
from networks.deepddf import DeepDDF
from networks.deepddf_rendering import DepthImage, render_depth
from networks.estimate import Estimate, apply_update

SECTIONS = ("rendering", "network", "latent_gradient")
"""The names a ``sections`` factory is called with, each entered once per iteration: ``"rendering"``
around DeepDDF's rendering of the active views (the :func:`~networks.deepddf_rendering.render_depth`
call in :func:`render_views`, made by :func:`prepare_step`), ``"network"`` around the network's
forward call, and — only for a network with the gradient-informed latent step —
``"latent_gradient"`` around :func:`~estimation.latent_gradient.latent_descent_direction`."""

Sections = Callable[[str], AbstractContextManager]
"""A ``sections`` factory: ``name`` (one of :data:`SECTIONS`) → a context manager entered around
that part."""


def no_sections(name: str) -> AbstractContextManager:
    """The default ``sections``: enters nothing."""
    return nullcontext()


@dataclass
class Views:
    """A batch of trajectories' observations. depth, mask: (B, K, H, W); intrinsics (B, K, 3, 3);
    cam_to_world (B, K, 4, 4); valid (B, K) bool (False for padded views). Treated as read-only:
    ``boxes`` is computed once."""

    depth: torch.Tensor
    mask: torch.Tensor
    intrinsics: torch.Tensor
    cam_to_world: torch.Tensor
    valid: torch.Tensor

    @cached_property
    def boxes(self) -> torch.Tensor:
        """(B, K, 2, 3) each view's box of observed object points
        (:func:`estimation.guards.view_boxes`)."""
        return view_boxes(self.depth, self.mask, self.intrinsics, self.cam_to_world)


@dataclass
class StepInputs:
    """One iteration's network inputs: observed, predicted, difference (B, K, C, h, w); condition
    (B, K, 7); view_mask (B, K) bool."""

    observed: torch.Tensor
    predicted: torch.Tensor
    difference: torch.Tensor
    condition: torch.Tensor
    view_mask: torch.Tensor


def object_to_world(estimate: Estimate) -> torch.Tensor:
    """(B, 4, 4) ``T_world_obj`` of the estimate."""
    return sim3_matrix(estimate.rotation(), estimate.s, estimate.p)


def render_views(
    deepddf: DeepDDF,
    estimate: Estimate,
    views: Views,
    selected: torch.Tensor,
    sections: Sections = no_sections,
    region: torch.Tensor | None = None,
) -> tuple[DepthImage, torch.Tensor]:
    """DeepDDF's depth at the estimate for the (B, K) ``selected`` views, flattened in (b, k) order:
    a :class:`DepthImage` of N = ``selected.sum()`` (N, H, W) images and their (N, 4, 4) camera →
    object transforms (no gradient: DeepDDF is frozen and the renderer is not differentiated
    through). ``region`` (N, H, W) bool limits the rendering to those pixels (:func:`render_depth`).
    The :func:`render_depth` call runs inside ``sections("rendering")``."""
    batch, count, height, width = views.depth.shape
    flat = selected.reshape(-1)
    cam_to_obj = (invert_affine(object_to_world(estimate))[:, None] @ views.cam_to_world).reshape(
        -1, 4, 4
    )[flat]
    per_view = torch.arange(batch, device=selected.device).repeat_interleave(count)[flat]
    with torch.no_grad(), sections("rendering"):
        rendered = render_depth(
            deepddf,
            estimate.z[per_view],
            views.intrinsics.reshape(-1, 3, 3)[flat],
            cam_to_obj,
            height,
            width,
            region=region,
        )
    return rendered, cam_to_obj


def prepare_step(
    deepddf: DeepDDF,
    estimate: Estimate,
    views: Views,
    active: torch.Tensor,
    crop_size: int,
    use_nocs: bool = True,
    sections: Sections = no_sections,
) -> StepInputs:
    """Render DeepDDF at the estimate for the active views and build the network inputs.

    Inactive views get zero images (the network masks them out). With ``use_nocs=False`` (the "w/o
    NOCS" ablation) the images are z-depth + mask instead of surface map + mask (C = 2).
    ``sections``: see :func:`render_views`. DeepDDF renders only the pixels the crops read
    (:func:`geometry.crops.crop_support` of the observed masks' boxes): the inputs equal those of a
    full rendering.
    """
    batch, count, height, width = views.depth.shape
    flat_active = active.reshape(-1)
    observed_depth = views.depth.reshape(-1, height, width)[flat_active]
    observed_mask = views.mask.reshape(-1, height, width)[flat_active]
    boxes = mask_box(observed_mask).to(observed_depth.dtype)
    rendered, cam_to_obj = render_views(
        deepddf, estimate, views, active, sections, crop_support(boxes, height, width)
    )
    intrinsics = views.intrinsics.reshape(-1, 3, 3)[flat_active]
    per_view = torch.arange(batch, device=active.device).repeat_interleave(count)[flat_active]
    if use_nocs:
        cam_to_world = views.cam_to_world.reshape(-1, 4, 4)[flat_active]
        pose_args = (estimate.rotation()[per_view], estimate.s[per_view], estimate.p[per_view])
        obs, obs_valid = surface_map(
            observed_depth, observed_mask, intrinsics, cam_to_world, *pose_args
        )
        pred, pred_valid = surface_map(
            rendered.depth, rendered.mask, intrinsics, cam_to_world, *pose_args
        )
        diff, xor = surface_map_difference(obs, obs_valid, pred, pred_valid)
        channels_last = [(obs, obs_valid), (pred, pred_valid), (diff, xor)]
    else:
        pred_valid = rendered.mask
        channels_last = [
            (observed_depth[..., None], observed_mask),
            (rendered.depth[..., None], pred_valid),
            ((observed_depth - rendered.depth)[..., None], observed_mask ^ pred_valid),
        ]
    images = []
    for values, valid in channels_last:
        image = torch.cat([values, valid[..., None].to(values.dtype)], dim=-1).permute(0, 3, 1, 2)
        cropped = crop_to_boxes(image, boxes, crop_size)
        full = cropped.new_zeros(batch * count, *cropped.shape[1:])
        full[flat_active] = cropped
        images.append(full.reshape(batch, count, *cropped.shape[1:]))
    condition = views.depth.new_zeros(batch * count, 7)
    condition[flat_active] = view_condition(intrinsics, cam_to_obj, (height, width), boxes)
    return StepInputs(*images, condition.reshape(batch, count, 7), active)


@dataclass
class LoopState:
    """What one iteration hands to the next: the detached (B, ·) estimate and this step's
    decoder-query inputs (B, K', query_input_dim) with their (B, K') mask (the learned momentum;
    None before the first step and for networks without a decoder), and ``up``: (B, 3) world-frame
    up axes every updated estimate is given as its ``d_g`` (the direction of gravity known: its
    rotation only turns about it), or None."""

    estimate: Estimate
    query_inputs: torch.Tensor | None = None
    query_mask: torch.Tensor | None = None
    up: torch.Tensor | None = None

    def rows(self, index: torch.Tensor) -> LoopState:
        """The state of the trajectories at ``index`` (a (N,) long tensor): multi-start keeps its
        best."""
        up = None if self.up is None else self.up[index]
        if self.query_inputs is None:
            return LoopState(self.estimate.rows(index), up=up)
        return LoopState(
            self.estimate.rows(index), self.query_inputs[index], self.query_mask[index], up
        )


@dataclass
class StepResult:
    """One iteration: ``updated`` (the new estimate, still attached to the graph: training takes its
    loss), the ``state`` for the next iteration, the (B, Q, K) ``attention`` (detached, or None) and
    the ``inputs``."""

    updated: Estimate
    state: LoopState
    attention: torch.Tensor | None
    inputs: StepInputs


def estimation_step(
    network: torch.nn.Module,
    deepddf: DeepDDF,
    views: Views,
    state: LoopState,
    active: torch.Tensor,
    iteration: int,
    crop_size: int = 128,
    sections: Sections = no_sections,
) -> StepResult:
    """One iteration of the loop on the (B, K) ``active`` views: render, build the inputs (and, for
    a network with ``config.latent_gradient_step`` > 0, the latent descent direction), run the
    network, apply its update (scale and translation clamped by :mod:`estimation.guards` to the
    active views' observations, non-finite values named with ``iteration``; the up axis replaced by
    ``state.up`` where given). The batch loop (:func:`estimate_shape_and_pose`) and the online
    estimator (:mod:`estimation.online`) both step with it."""
    inputs = prepare_step(
        deepddf, state.estimate, views, active, crop_size, network.config.use_nocs, sections
    )
    gradient_step = {}  # a network without the step is called without the argument
    if getattr(network.config, "latent_gradient_step", 0.0) > 0:
        with sections("latent_gradient"):
            gradient_step["latent_direction"] = latent_descent_direction(
                deepddf,
                state.estimate,
                views.depth,
                views.mask,
                views.intrinsics,
                views.cam_to_world,
                active,
            )
    with sections("network"):
        output = network(
            inputs.observed,
            inputs.predicted,
            inputs.difference,
            inputs.condition,
            active,
            state.estimate,
            previous_query_inputs=state.query_inputs,
            previous_mask=state.query_mask,
            **gradient_step,
        )
    bounds = bounds_of_views(views.boxes, active)
    updated = guarded(apply_update(state.estimate, output.update), iteration, bounds)
    if state.up is not None:  # Estimate.rotation() keeps d_g exact and makes d_r orthogonal to it
        updated = Estimate(updated.p, state.up, updated.d_r, updated.s, updated.z)
    query_inputs = None if output.query_inputs is None else output.query_inputs.detach()
    attention = None if output.attention is None else output.attention.detach()
    return StepResult(
        updated, LoopState(updated.detach(), query_inputs, active, state.up), attention, inputs
    )


@dataclass
class EstimationResult:
    """``estimates``: the T + 1 estimates (the initial one first), detached; ``attention``: per
    iteration the (B, Q, K) map of the last attention layer (or None); ``inputs``: the last
    iteration's inputs."""

    estimates: list[Estimate]
    attention: list[torch.Tensor | None]
    inputs: StepInputs


def active_views(views: Views, iteration: int, views_every: int) -> torch.Tensor:
    """(B, K) the views used at ``iteration``: the first ``1 + iteration // views_every`` valid
    ones."""
    positions = torch.arange(views.depth.shape[1], device=views.depth.device)
    return (positions[None, :] < 1 + iteration // views_every) & views.valid


def estimate_shape_and_pose(
    network: torch.nn.Module,
    deepddf: DeepDDF,
    views: Views,
    initial: Estimate,
    iterations: int = 10,
    views_every: int = 2,
    crop_size: int = 128,
    on_iteration: Callable[[int, Estimate], None] | None = None,
    sections: Sections = no_sections,
) -> EstimationResult:
    """Run TransPoser (or the baseline) for ``iterations`` steps from ``initial``.

    Args:
        network: :class:`networks.transposer.TransPoser` or
            :class:`networks.baseline_ma.BaselineMA`.
        deepddf: the frozen shape model (its latent space is the estimate's ``z``).
        views: the trajectories' observations (:class:`Views`).
        initial: the (B, ·) starting estimate.
        on_iteration: called with ``(t, estimate_after_step_t)`` before it is detached (training:
            loss, backward, optimiser step).
        sections: a context-manager factory entered around each iteration's parts, called with the
            names in :data:`SECTIONS` (module docstring); the default enters nothing.
    """
    return run_iterations(
        network,
        deepddf,
        views,
        LoopState(initial.detach()),
        range(iterations),
        views_every,
        crop_size,
        on_iteration,
        sections,
    )[0]


def run_iterations(
    network: torch.nn.Module,
    deepddf: DeepDDF,
    views: Views,
    state: LoopState,
    steps: range,
    views_every: int = 2,
    crop_size: int = 128,
    on_iteration: Callable[[int, Estimate], None] | None = None,
    sections: Sections = no_sections,
) -> tuple[EstimationResult, LoopState]:
    """Iterations ``steps`` (e.g. ``range(k, T)``: the view schedule follows the iteration number)
    from ``state``: ``(result, the state after the last)``, where ``result.estimates`` starts with
    ``state``'s estimate. :func:`estimate_shape_and_pose` runs ``range(T)`` from a fresh state;
    multi-start (:mod:`estimation.multi_start`) runs ``range(k)`` on every start and ``range(k, T)``
    on the ones it keeps."""
    estimates, attentions, inputs = [state.estimate], [], None
    for t in steps:
        step = estimation_step(
            network,
            deepddf,
            views,
            state,
            active_views(views, t, views_every),
            t,
            crop_size,
            sections,
        )
        if on_iteration is not None:
            on_iteration(t, step.updated)
        state, inputs = step.state, step.inputs
        estimates.append(state.estimate)
        attentions.append(step.attention)
    return EstimationResult(estimates, attentions, inputs), state
