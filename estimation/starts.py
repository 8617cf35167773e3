"""Where an estimate starts: the strategies an estimation module draws its initial estimates from.

- :class:`SyntheticStart`, supplement B.4 on synthetic trajectories: around the true pose (the
  truth's translation plus noise, a random scale, a rotation drawn by one of
  :data:`estimation.initial_estimate.INIT_ROTATIONS`).
- :class:`ObservedStart`, the supplement's start on real scans: from the first frame alone (the
  masked points' median, upright with a random yaw, the category's bounding-box diagonal),
  :func:`~estimation.initial_estimate. observed_initial_estimate`.

Both are called with a batch (the data contracts' fields), the (Z,) mean latent, ``fixed`` (seed
each trajectory's draw from ``seed``, its instance and its trajectory index, as validation and test
do; else torch's global generator, as training does) and H ``starts`` per trajectory, and return
(B·H, ·) estimates, trajectory-major (:mod:`estimation.multi_start`). A test may ask for another
rotation mode than the start's own (``rotation_mode``, ``rotation_max_deg``: the basin of
convergence).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from estimation.initial_estimate import (
    check_rotation_mode,
    initial_estimate,
    observed_initial_estimate,
    sample_seed,
)
from networks.estimate import Estimate


@dataclass(frozen=True)
class SyntheticStart:
    """Supplement B.4's initial estimates (:func:`estimation.initial_estimate.initial_estimate`):
    translation = truth + U[−noise, noise] per axis, scale U[scale_range] per axis, the rotation
    drawn by ``rotation`` and ``rotation_max_deg``
    (:data:`estimation.initial_estimate.INIT_ROTATIONS`); ``seed`` fixes validation's and test's."""

    translation_noise: float = 0.3
    scale_range: tuple[float, float] = (0.7, 1.3)
    rotation: str = "haar"
    rotation_max_deg: float = 90.0
    seed: int = 0

    def __post_init__(self):
        check_rotation_mode(self.rotation, self.rotation_max_deg)
        object.__setattr__(self, "scale_range", tuple(self.scale_range))

    def __call__(
        self,
        batch: dict[str, torch.Tensor],
        mean_latent: torch.Tensor,
        fixed: bool,
        starts: int = 1,
        rotation_mode: str | None = None,
        rotation_max_deg: float | None = None,
    ) -> Estimate:
        """The batch's initial estimates (module docstring); needs its true ``translation`` and
        ``rotation``."""
        seeds = None
        if fixed:
            seeds = [
                sample_seed(self.seed, int(i), int(t))
                for i, t in zip(batch["instance"], batch["trajectory"], strict=True)
            ]
        return initial_estimate(
            batch["translation"],
            mean_latent,
            self.translation_noise,
            self.scale_range,
            seeds,
            rotation=batch["rotation"],
            rotation_mode=rotation_mode or self.rotation,
            rotation_max_deg=self.rotation_max_deg
            if rotation_max_deg is None
            else rotation_max_deg,
            starts=starts,
        )

    def description(self) -> dict:
        """What ``test_errors.json`` records of the start."""
        return {"init_rotation": self.rotation, "init_rotation_max_deg": self.rotation_max_deg}


@dataclass(frozen=True)
class ObservedStart:
    """The real-data start (module docstring): the category's initial bounding-box
    ``diagonal_metres`` (:data:`estimation.initial_estimate.INITIAL_DIAGONAL_METRES`), ``seed``
    fixing each object's yaw."""

    diagonal_metres: float
    seed: int = 0

    def __call__(
        self,
        batch: dict[str, torch.Tensor],
        mean_latent: torch.Tensor,
        fixed: bool,
        starts: int = 1,
        rotation_mode: str | None = None,
        rotation_max_deg: float | None = None,
    ) -> Estimate:
        """The batch's initial estimates from each object's first frame and its ``up`` (the floor
        normal).

        Raises:
            ValueError: for a ``rotation_mode`` other than ``yaw`` (the only rotation this start
                knows).
        """
        if rotation_mode not in (None, "yaw"):
            raise ValueError(
                f"the observed start is upright with a random yaw; rotation_mode {rotation_mode!r} "
                "needs the true pose (a synthetic start)"
            )
        seeds = [sample_seed(self.seed, int(i), 0) for i in batch["instance"]] if fixed else None
        first = {
            name: batch[name][:, 0] for name in ("depth", "mask", "intrinsics", "cam_to_world")
        }
        diagonal = torch.full(
            (len(batch["up"]),),
            self.diagonal_metres,
            dtype=first["depth"].dtype,
            device=first["depth"].device,
        )
        return observed_initial_estimate(
            first["depth"],
            first["mask"],
            first["intrinsics"],
            first["cam_to_world"],
            batch["up"],
            diagonal,
            mean_latent,
            seeds,
            starts,
        )

    def description(self) -> dict:
        """What ``test_errors.json`` records of the start."""
        return {"init_rotation": "yaw", "observed": True, "diagonal_metres": self.diagonal_metres}
