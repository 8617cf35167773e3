"""The TransPoser module's settings, grouped and typed (with :class:`estimation.estimators.Schedule`, the loss
weights, the multi-start and the refinement): the module reads these attributes, never its ``hparams`` (which
only record its constructor's arguments for checkpoints and configs).

A module that builds on :class:`~lightning_modules.transposer_module.TransPoserModule` with other arguments
(the classical optimisers, the Scan2CAD fine-tuning) passes its values to the parent's constructor, which turns
them into these objects; nothing is patched afterwards.
"""

from __future__ import annotations

from dataclasses import dataclass

from estimation.estimators import Schedule
from estimation.initial_estimate import check_rotation_mode


@dataclass(frozen=True)
class Curriculum:
    """Training's iteration count: ``warmup_iterations`` during the first ``warmup_epochs`` epochs, then the
    schedule's."""

    warmup_iterations: int = 5
    warmup_epochs: int = 80

    def iterations(self, epoch: int, schedule: Schedule) -> int:
        """The iteration count of ``epoch``."""
        return self.warmup_iterations if epoch < self.warmup_epochs else schedule.iterations

    def finished(self, epoch: int) -> bool:
        """Whether ``epoch`` runs the final iteration count (the checkpoint choice considers only those)."""
        return epoch >= self.warmup_epochs


@dataclass(frozen=True)
class Initialisation:
    """Supplement B.4's initial estimates (:func:`estimation.initial_estimate.initial_estimate`): translation =
    truth + U[−noise, noise] per axis, scale U[scale_range] per axis, the rotation drawn by ``rotation`` and
    ``rotation_max_deg`` (:data:`estimation.initial_estimate.INIT_ROTATIONS`); ``seed`` fixes validation's and
    test's."""

    translation_noise: float = 0.3
    scale_range: tuple[float, float] = (0.7, 1.3)
    rotation: str = "haar"
    rotation_max_deg: float = 90.0
    seed: int = 0

    def __post_init__(self):
        check_rotation_mode(self.rotation, self.rotation_max_deg)
        object.__setattr__(self, "scale_range", tuple(self.scale_range))


@dataclass(frozen=True)
class ShapeEvaluation:
    """How S is measured: ``chamfer_points`` points on the true mesh, DeepDDF's shape fused from views of
    ``fusion_views_size``² pixels (:func:`estimation.shape_inference.fuse_point_cloud`)."""

    chamfer_points: int = 10000
    fusion_views_size: int = 64
