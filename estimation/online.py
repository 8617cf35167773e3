"""Online estimation: frames in, the current shape and pose estimate out, with the training loop's
own step.

:class:`OnlineEstimator` keeps a trajectory's views and the loop state
(:class:`~estimation.loop.LoopState`); every :meth:`~OnlineEstimator.add_frame` appends a view and
runs ``iterations_per_frame`` iterations of :func:`~estimation.loop.estimation_step` on all views so
far (the paper: 2 per new view). Fed the views of a trajectory one by one, it reproduces the batch
loop (:func:`~estimation.loop.estimate_shape_and_pose` with ``views_every = iterations_per_frame``)
iteration for iteration.

Frames: poses are given as ``T_world_cam`` in any world frame (OpenCV cameras); inside, as in
training, the world is the first camera, and estimates are returned in the caller's world frame
again. Units: depth in the world's units (metres for real sensors), 0 = no measurement; the object
pose is ``x_world = R (s ⊙ x_obj) + p`` (docs/conventions.md).

**Multi-start** (``multi_start``, :class:`estimation.multi_start.MultiStart`): H hypotheses (H yaws
about the up axis) run side by side as one batch while the first frames arrive; once
``scored_after`` iterations have run, each new frame's iterations end with the ``kept`` best-scored
hypotheses kept, and every report is the best-scored hypothesis so far. **Upright starts**: ``up``,
the world's up direction (e.g. ScanNet's +Z, a robot's gravity), makes every start stand upright in
the caller's world; without it the object stands along the first camera's up (−y). Every estimate
comes with its score (:mod:`estimation.estimate_score`), a confidence signal (docs/confidence.md).

Build one from a trained TransPoser checkpoint with
:meth:`lightning_modules.transposer_module.TransPoserModule.online_estimator`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from estimation.estimate_score import estimate_score
from estimation.initial_estimate import masked_points_median
from estimation.loop import LoopState, Views, estimation_step, prepare_step
from estimation.multi_start import SINGLE_START, MultiStart, best_rows, repeat_views
from estimation.observation_checks import check_observations
from estimation.pose_refinement import PoseRefinement, refine_pose
from geometry.rotations import spread_yaws, two_axis_to_matrix
from geometry.transforms import invert_rigid, sim3_matrix
from networks.deepddf import DeepDDF
from networks.estimate import Estimate

UPRIGHT_IN_CAMERA = torch.tensor([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
"""The default initial rotation in the first camera's frame: the object's +Y along the camera's up
(−y)."""
CAMERA_RIGHT = (1.0, 0.0, 0.0)
"""An upright start's red axis (object +X) is the first camera's x (right) made perpendicular to
``up``."""


@dataclass
class OnlineEstimate:
    """The estimate after a frame, in the caller's world frame.

    Attributes:
        translation: (3,) ``p``. rotation: (3, 3) ``R``. scale: (3,) ``s`` (world units per
            canonical unit).
        latent: (Z,) the DeepDDF shape code.
        silhouette_mismatch: (K,) per view seen so far, the fraction of its crop where exactly one
            of the observed and the estimate's rendered masks is set (0: the silhouettes agree).
        score: how well DeepDDF's rendering at the estimate explains all views so far
            (:mod:`estimation.estimate_score`: 0 best, 1 worst) — the confidence signal.
        frames: K, the views seen so far. iterations: iterations run in all. hypotheses: how many
            multi-start hypotheses are still running (1 without multi-start).
    """

    translation: torch.Tensor
    rotation: torch.Tensor
    scale: torch.Tensor
    latent: torch.Tensor
    silhouette_mismatch: torch.Tensor
    score: float
    frames: int
    iterations: int
    hypotheses: int = 1


class OnlineEstimator:
    """TransPoser (or the baseline) run frame by frame on one object.

    Args:
        network: the trained network (put in eval mode here). deepddf: its frozen DeepDDF.
        mean_latent: (Z,) the initial shape (the mean training latent).
        iterations_per_frame: iterations after each new frame (2, the paper's view interval).
        crop_size: the network's input size (the training run's ``crop_size``).
        initial_scale: the default initial scale (canonical units are a unit bounding-box diagonal;
            1 m for chairs and displays, 2 m for cabinets and tables in the paper's real-data
            set-up).
        multi_start: H hypotheses, when to prune and how many to keep (module docstring;
            ``scored_after`` counts iterations, None: never prune).
        up: (3,) the up direction in the caller's world frame (e.g. ``(0, 0, 1)`` for ScanNet);
            None: the first camera's up.
    """

    def __init__(
        self,
        network: torch.nn.Module,
        deepddf: DeepDDF,
        mean_latent: torch.Tensor,
        iterations_per_frame: int = 2,
        crop_size: int = 128,
        initial_scale: float = 1.0,
        multi_start: MultiStart = SINGLE_START,
        up: torch.Tensor | None = None,
    ):
        if iterations_per_frame < 1:
            raise ValueError(f"iterations_per_frame must be at least 1, got {iterations_per_frame}")
        if not initial_scale > 0:
            raise ValueError(f"initial_scale must be positive, got {initial_scale}")
        if up is not None:
            up = torch.as_tensor(up, dtype=torch.float64)
            if up.shape != (3,) or not torch.isfinite(up).all() or float(up.norm()) < 1e-6:
                raise ValueError(f"up must be a finite, non-zero 3-vector, got {up.tolist()}")
        self.network, self.deepddf = network.eval(), deepddf.eval()
        self.mean_latent = mean_latent.detach()
        self.iterations_per_frame, self.crop_size, self.initial_scale = (
            iterations_per_frame,
            crop_size,
            initial_scale,
        )
        self.multi_start, self.up = multi_start, up
        self.reset()

    def reset(self) -> None:
        """Forget the trajectory: the next frame starts a new one."""
        self.frames: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]] = []
        self.world_from_first: torch.Tensor | None = None  # T_world_cam0 of the caller's world
        self.state: LoopState | None = None
        self.best: Estimate | None = None  # the (1, ·) best-scored estimate after the last frame
        self.iterations = 0

    def initial_estimate(
        self,
        depth: torch.Tensor,
        mask: torch.Tensor,
        intrinsics: torch.Tensor,
        world_from_camera: torch.Tensor | None = None,
    ) -> Estimate:
        """The default start, in the first camera's frame: translation the median of the first
        frame's masked points (:func:`~estimation.initial_estimate.masked_points_median`), the
        object upright (its +Y along ``up``, seen in the first camera whose ``T_world_cam`` is
        ``world_from_camera``; without ``up`` along the camera's −y: :data:`UPRIGHT_IN_CAMERA`) and
        H yaws about it, scale ``initial_scale``, the mean latent: an (H, ·) estimate."""
        device, dtype = depth.device, depth.dtype
        identity = torch.eye(4, device=device, dtype=dtype)[None]  # the first camera is the world
        translation = masked_points_median(depth[None], mask[None], intrinsics[None], identity)
        if self.up is None or world_from_camera is None:
            upright = UPRIGHT_IN_CAMERA.to(device, torch.float64)
        else:
            # into the first camera's frame
            up = world_from_camera[:3, :3].double().T @ self.up.to(device)
            upright = two_axis_to_matrix(
                up, torch.tensor(CAMERA_RIGHT, dtype=torch.float64, device=device)
            )
        starts = self.multi_start.starts
        rotation = (upright @ spread_yaws(starts, torch.float64).to(device)).to(dtype)
        return Estimate.from_pose(
            rotation,
            torch.full((starts, 3), self.initial_scale, device=device, dtype=dtype),
            translation.expand(starts, 3),
            self.mean_latent.to(device, dtype).expand(starts, -1),
        )

    @staticmethod
    def check_frame(
        depth: torch.Tensor,
        mask: torch.Tensor,
        intrinsics: torch.Tensor,
        world_from_camera: torch.Tensor,
        name: str,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The batch path's observation checks
        (:func:`estimation.observation_checks.check_observations`) on one frame: ``(depth, mask)``
        cleaned of invalid mask pixels, or a ``ValueError`` naming ``name`` and the field (an empty
        mask, a mask without valid depth, intrinsics or a pose that are not ones)."""
        views = Views(
            depth[None, None],
            mask[None, None],
            intrinsics[None, None],
            world_from_camera[None, None],
            torch.ones(1, 1, dtype=torch.bool, device=depth.device),
        )
        checked, _ = check_observations(views, [name])
        return checked.depth[0, 0], checked.mask[0, 0]

    @torch.no_grad()
    def add_frame(
        self,
        depth: torch.Tensor,
        mask: torch.Tensor,
        intrinsics: torch.Tensor,
        world_from_camera: torch.Tensor,
        initial: Estimate | None = None,
        name: str | None = None,
    ) -> OnlineEstimate:
        """Add one frame and refine the estimate.

        Args:
            depth: (H, W) z-depth, 0 = no measurement. mask: (H, W) bool, the object's pixels.
            intrinsics: (3, 3) ``K``. world_from_camera: (4, 4) ``T_world_cam`` (rigid).
            initial: for the first frame only, a (1, ·) starting estimate in the caller's world
                frame (with H starts, turned by H yaws about its own up axis), or (H, ·) hypotheses
                (default: :meth:`initial_estimate`).
            name: how errors name the frame (default ``frame <n>``).

        Returns:
            The estimate after ``iterations_per_frame`` more iterations.

        Raises:
            ValueError: for a frame the batch path would refuse (:meth:`check_frame`), before
                anything changes.
        """
        if self.frames and initial is not None:
            raise ValueError(
                "initial applies to the first frame of a trajectory (call reset() to start again)"
            )
        if self.frames and depth.shape != self.frames[0][0].shape:
            raise ValueError(
                f"frame {len(self.frames)}: depth {tuple(depth.shape)} differs from the first "
                f"frame's {tuple(self.frames[0][0].shape)}"
            )
        name = name or f"frame {len(self.frames)}"
        depth, mask = self.check_frame(depth, mask, intrinsics, world_from_camera, name)
        if self.world_from_first is None:
            self.world_from_first = world_from_camera
        first_from_world = invert_rigid(self.world_from_first)
        self.frames.append((depth, mask, intrinsics, first_from_world @ world_from_camera))
        views = self._views()
        if self.state is None:
            start = (
                self.initial_estimate(depth, mask, intrinsics, world_from_camera)
                if initial is None
                else self._starts_from(self._to_first_camera(initial, first_from_world))
            )
            self.state = self.multi_start.initial_state(start)
        rows = len(self.state.estimate.p)
        views = repeat_views(views, rows) if rows > 1 else views
        for _ in range(self.iterations_per_frame):
            step = estimation_step(
                self.network,
                self.deepddf,
                views,
                self.state,
                views.valid,
                self.iterations,
                self.crop_size,
            )
            self.state, self.iterations = step.state, self.iterations + 1
        score = estimate_score(
            self.deepddf, self.state.estimate, views, views.valid, self.multi_start.depth_tolerance
        )
        best = int(score.argmin())
        estimate = self.best = self.state.estimate.rows(torch.tensor([best], device=score.device))
        # the XOR channel, per view
        mismatch = step.inputs.difference[best, :, -1].flatten(1).mean(1)
        schedule = self.multi_start
        if (
            rows > schedule.kept
            and schedule.scored_after is not None
            and self.iterations >= schedule.scored_after
        ):
            kept = best_rows(score[None], schedule.kept)
            self.state = self.state.rows(kept)
        return self._report(estimate, mismatch, float(score[best]))

    def refined(self, settings: PoseRefinement) -> OnlineEstimate:
        """The estimate after the last frame, refined over every frame so far
        (:func:`estimation.pose_refinement. refine_pose`: Adam on its pose through DeepDDF, the
        latent kept), with its silhouette mismatch and score. The trajectory goes on from the
        learned estimate: a later frame does not start from the refined one.

        Raises:
            ValueError: before the first frame.
        """
        if self.best is None:
            raise ValueError("refined: no frame has been added yet")
        views = self._views()
        with torch.no_grad():
            estimate = refine_pose(self.deepddf, views, self.best, settings)
            inputs = prepare_step(
                self.deepddf,
                estimate,
                views,
                views.valid,
                self.crop_size,
                self.network.config.use_nocs,
            )
            score = estimate_score(
                self.deepddf, estimate, views, views.valid, self.multi_start.depth_tolerance
            )
        return self._report(
            estimate, inputs.difference[0, :, -1].flatten(1).mean(1), float(score[0])
        )

    def _views(self) -> Views:
        """The (1, K) views of the frames so far, in the first camera's frame."""
        return Views(
            *(torch.stack(parts)[None] for parts in zip(*self.frames, strict=True)),
            torch.ones(1, len(self.frames), dtype=torch.bool, device=self.frames[0][0].device),
        )

    def _starts_from(self, initial: Estimate) -> Estimate:
        """A caller's (1, ·) start turned by the H yaws about its up axis; (H, ·) hypotheses as they
        are."""
        starts = self.multi_start.starts
        if len(initial.p) == starts:
            return initial
        if len(initial.p) != 1:
            raise ValueError(
                f"initial: give 1 estimate or {starts} (multi_start.starts), got {len(initial.p)}"
            )
        yaws = spread_yaws(starts, torch.float64).to(initial.p.device)
        rotation = (initial.rotation().double() @ yaws).to(initial.p.dtype)
        repeat = [value.expand(starts, -1) for value in (initial.s, initial.p, initial.z)]
        return Estimate.from_pose(rotation, *repeat)

    @staticmethod
    def _to_first_camera(estimate: Estimate, first_from_world: torch.Tensor) -> Estimate:
        rotation = first_from_world[:3, :3] @ estimate.rotation()
        translation = (first_from_world[:3, :3] @ estimate.p[..., None])[..., 0] + first_from_world[
            :3, 3
        ]
        return Estimate.from_pose(rotation, estimate.s, translation, estimate.z)

    def _report(self, estimate: Estimate, mismatch: torch.Tensor, score: float) -> OnlineEstimate:
        """The (1, ·) ``estimate`` (first-camera frame) in the caller's world frame, with its
        per-view silhouette ``mismatch`` and ``score``."""
        world = self.world_from_first @ sim3_matrix(estimate.rotation(), estimate.s, estimate.p)[0]
        return OnlineEstimate(
            translation=world[:3, 3],
            rotation=self.world_from_first[:3, :3] @ estimate.rotation()[0],
            scale=estimate.s[0],
            latent=estimate.z[0],
            silhouette_mismatch=mismatch,
            score=score,
            frames=len(self.frames),
            iterations=self.iterations,
            hypotheses=len(self.state.estimate.p),
        )
