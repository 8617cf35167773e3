"""Online estimation: frames in, the current shape and pose estimate out, with the training loop's own step.

:class:`OnlineEstimator` keeps a trajectory's views and the loop state (:class:`~estimation.loop.LoopState`);
every :meth:`~OnlineEstimator.add_frame` appends a view and runs ``iterations_per_frame`` iterations of
:func:`~estimation.loop.estimation_step` on all views so far (the paper: 2 per new view). Fed the views of a
trajectory one by one, it reproduces the batch loop (:func:`~estimation.loop.estimate_shape_and_pose` with
``views_every = iterations_per_frame``) iteration for iteration.

Frames: poses are given as ``T_world_cam`` in any world frame (OpenCV cameras); inside, as in training, the
world is the first camera, and estimates are returned in the caller's world frame again. Units: depth in
the world's units (metres for real sensors), 0 = no measurement; the object pose is
``x_world = R (s ⊙ x_obj) + p`` (docs/conventions.md).

Build one from a trained TransPoser checkpoint with
:meth:`lightning_modules.transposer_module.TransPoserModule.online_estimator`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from estimation.initial_estimate import masked_points_median
from estimation.loop import LoopState, Views, estimation_step
from estimation.observation_checks import check_observations
from geometry.transforms import invert_rigid, sim3_matrix
from networks.deepddf import DeepDDF
from networks.estimate import Estimate

UPRIGHT_IN_CAMERA = torch.tensor([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
"""The default initial rotation in the first camera's frame: the object's +Y along the camera's up (−y)."""


@dataclass
class OnlineEstimate:
    """The estimate after a frame, in the caller's world frame.

    Attributes:
        translation: (3,) ``p``. rotation: (3, 3) ``R``. scale: (3,) ``s`` (world units per canonical unit).
        latent: (Z,) the DeepDDF shape code.
        silhouette_mismatch: (K,) per view seen so far, the fraction of its crop where exactly one of the
            observed and the estimate's rendered masks is set (0: the silhouettes agree) — a confidence signal.
        frames: K, the views seen so far. iterations: iterations run in all.
    """

    translation: torch.Tensor
    rotation: torch.Tensor
    scale: torch.Tensor
    latent: torch.Tensor
    silhouette_mismatch: torch.Tensor
    frames: int
    iterations: int


class OnlineEstimator:
    """TransPoser (or the baseline) run frame by frame on one object.

    Args:
        network: the trained network (put in eval mode here). deepddf: its frozen DeepDDF.
        mean_latent: (Z,) the initial shape (the mean training latent).
        iterations_per_frame: iterations after each new frame (2, the paper's view interval).
        crop_size: the network's input size (the training run's ``crop_size``).
        initial_scale: the default initial scale (canonical units are a unit bounding-box diagonal; 1 m
            for chairs and displays, 2 m for cabinets and tables in the paper's real-data set-up).
    """

    def __init__(self, network: torch.nn.Module, deepddf: DeepDDF, mean_latent: torch.Tensor,
                 iterations_per_frame: int = 2, crop_size: int = 128, initial_scale: float = 1.0):
        if iterations_per_frame < 1:
            raise ValueError(f"iterations_per_frame must be at least 1, got {iterations_per_frame}")
        self.network, self.deepddf = network.eval(), deepddf.eval()
        self.mean_latent = mean_latent.detach()
        self.iterations_per_frame, self.crop_size, self.initial_scale = iterations_per_frame, crop_size, initial_scale
        self.reset()

    def reset(self) -> None:
        """Forget the trajectory: the next frame starts a new one."""
        self.frames: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]] = []
        self.world_from_first: torch.Tensor | None = None  # T_world_cam0 of the caller's world
        self.state: LoopState | None = None
        self.iterations = 0

    def initial_estimate(self, depth: torch.Tensor, mask: torch.Tensor, intrinsics: torch.Tensor) -> Estimate:
        """The default start, in the first camera's frame: translation the median of the first frame's masked
        points (:func:`~estimation.initial_estimate.masked_points_median`), the object upright
        (:data:`UPRIGHT_IN_CAMERA`), scale ``initial_scale``, the mean latent."""
        device, dtype = depth.device, depth.dtype
        identity = torch.eye(4, device=device, dtype=dtype)[None]  # the first camera is the world
        translation = masked_points_median(depth[None], mask[None], intrinsics[None], identity)
        return Estimate.from_pose(UPRIGHT_IN_CAMERA.to(device, dtype)[None],
                                  torch.full((1, 3), self.initial_scale, device=device, dtype=dtype),
                                  translation, self.mean_latent.to(device, dtype)[None])

    @staticmethod
    def check_frame(depth: torch.Tensor, mask: torch.Tensor, intrinsics: torch.Tensor,
                    world_from_camera: torch.Tensor, name: str) -> tuple[torch.Tensor, torch.Tensor]:
        """The batch path's observation checks (:func:`estimation.observation_checks.check_observations`) on one
        frame: ``(depth, mask)`` cleaned of invalid mask pixels, or a ``ValueError`` naming ``name`` and the
        field (an empty mask, a mask without valid depth, intrinsics or a pose that are not ones)."""
        views = Views(depth[None, None], mask[None, None], intrinsics[None, None], world_from_camera[None, None],
                      torch.ones(1, 1, dtype=torch.bool, device=depth.device))
        checked, _ = check_observations(views, [name])
        return checked.depth[0, 0], checked.mask[0, 0]

    @torch.no_grad()
    def add_frame(self, depth: torch.Tensor, mask: torch.Tensor, intrinsics: torch.Tensor,
                  world_from_camera: torch.Tensor, initial: Estimate | None = None,
                  name: str | None = None) -> OnlineEstimate:
        """Add one frame and refine the estimate.

        Args:
            depth: (H, W) z-depth, 0 = no measurement. mask: (H, W) bool, the object's pixels.
            intrinsics: (3, 3) ``K``. world_from_camera: (4, 4) ``T_world_cam`` (rigid).
            initial: for the first frame only, a (1, ·) starting estimate in the caller's world frame
                (default: :meth:`initial_estimate`).
            name: how errors name the frame (default ``frame <n>``).

        Returns:
            The estimate after ``iterations_per_frame`` more iterations.

        Raises:
            ValueError: for a frame the batch path would refuse (:meth:`check_frame`), before anything changes.
        """
        if self.frames and initial is not None:
            raise ValueError("initial applies to the first frame of a trajectory (call reset() to start again)")
        if self.frames and depth.shape != self.frames[0][0].shape:
            raise ValueError(f"frame {len(self.frames)}: depth {tuple(depth.shape)} differs from the first "
                             f"frame's {tuple(self.frames[0][0].shape)}")
        name = name or f"frame {len(self.frames)}"
        depth, mask = self.check_frame(depth, mask, intrinsics, world_from_camera, name)
        if self.world_from_first is None:
            self.world_from_first = world_from_camera
        first_from_world = invert_rigid(self.world_from_first)
        self.frames.append((depth, mask, intrinsics, first_from_world @ world_from_camera))
        views = Views(*(torch.stack(parts)[None] for parts in zip(*self.frames, strict=True)),
                      torch.ones(1, len(self.frames), dtype=torch.bool, device=depth.device))
        if self.state is None:
            start = self.initial_estimate(depth, mask, intrinsics) if initial is None else \
                self._to_first_camera(initial, first_from_world)
            self.state = LoopState(start)
        for _ in range(self.iterations_per_frame):
            step = estimation_step(self.network, self.deepddf, views, self.state, views.valid, self.iterations,
                                   self.crop_size)
            self.state, self.iterations = step.state, self.iterations + 1
        return self._report(step.inputs)

    @staticmethod
    def _to_first_camera(estimate: Estimate, first_from_world: torch.Tensor) -> Estimate:
        rotation = first_from_world[:3, :3] @ estimate.rotation()
        translation = (first_from_world[:3, :3] @ estimate.p[..., None])[..., 0] + first_from_world[:3, 3]
        return Estimate.from_pose(rotation, estimate.s, translation, estimate.z)

    def _report(self, inputs) -> OnlineEstimate:
        estimate = self.state.estimate
        world = self.world_from_first @ sim3_matrix(estimate.rotation(), estimate.s, estimate.p)[0]
        mismatch = inputs.difference[0, :, -1].flatten(1).mean(1)  # the XOR channel, per view
        return OnlineEstimate(translation=world[:3, 3], rotation=self.world_from_first[:3, :3] @ estimate.rotation()[0],
                              scale=estimate.s[0], latent=estimate.z[0], silhouette_mismatch=mismatch,
                              frames=len(self.frames), iterations=self.iterations)
