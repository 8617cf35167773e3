"""The estimation modules' settings, grouped and typed (with
:class:`estimation.estimators.Schedule`, the start of :mod:`estimation.starts`, the loss weights,
the multi-start and the refinement): the modules read these attributes, never their ``hparams``
(which only record a module's constructor arguments for checkpoints and configs).
"""

from __future__ import annotations

from dataclasses import dataclass

from estimation.estimators import Schedule


@dataclass(frozen=True)
class Curriculum:
    """Training's iteration count: ``warmup_iterations`` during the first ``warmup_epochs`` epochs,
    then the schedule's."""

    warmup_iterations: int = 5
    warmup_epochs: int = 80

    def iterations(self, epoch: int, schedule: Schedule) -> int:
        """The iteration count of ``epoch``."""
        return self.warmup_iterations if epoch < self.warmup_epochs else schedule.iterations

    def finished(self, epoch: int) -> bool:
        """Whether ``epoch`` runs the final iteration count (the checkpoint choice considers only
        those)."""
        return epoch >= self.warmup_epochs


@dataclass(frozen=True)
class ShapeEvaluation:
    """How S is measured: ``chamfer_points`` points on the true mesh, DeepDDF's shape fused from
    views of ``fusion_views_size``² pixels (:func:`estimation.shape_inference.fuse_point_cloud`)."""

    chamfer_points: int = 10000
    fusion_views_size: int = 64
