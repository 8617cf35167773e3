"""The estimate TransPoser refines and the update it predicts (supplement B.1): ``Estimate``,
``Update``, ``apply_update``. Frames: the estimate lives in the world frame (the first camera);
``Δp``, ``Δd_g``, ``Δd_r`` are predicted in the current estimate's object frame and rotated into the
world by the current ``R``."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as F

from geometry.rotations import two_axis_to_matrix

PARAMETER_DIMS = {"p": 3, "d_g": 3, "d_r": 3, "s": 3}
"""The pose parameters and their sizes; the latent ``z`` has the config's ``latent_dim``."""


@dataclass
class Estimate:
    """The current pose and shape estimate (supplement B.1), world frame = the first camera.

    ``x_world = R (s ⊙ x_obj) + p`` with ``R = two_axis_to_matrix(d_g, d_r)``.

    Attributes:
        p: (B, 3) translation. d_g: (B, 3) unit up axis R[:, 1]. d_r: (B, 3) unit red axis R[:, 0].
        s: (B, 3) positive anisotropic scale. z: (B, Z) DeepDDF latent.
    """

    p: torch.Tensor
    d_g: torch.Tensor
    d_r: torch.Tensor
    s: torch.Tensor
    z: torch.Tensor

    @classmethod
    def from_pose(
        cls,
        rotation: torch.Tensor,
        scale: torch.Tensor,
        translation: torch.Tensor,
        latent: torch.Tensor,
    ) -> Estimate:
        """From (B, 3, 3) rotation, (B, 3) scale, (B, 3) translation and (B, Z) latent."""
        return cls(
            p=translation, d_g=rotation[..., :, 1], d_r=rotation[..., :, 0], s=scale, z=latent
        )

    def rotation(self) -> torch.Tensor:
        """(B, 3, 3) ``R`` rebuilt from the axes by Gram–Schmidt (``d_g`` kept exact)."""
        return two_axis_to_matrix(self.d_g, self.d_r)

    def detach(self) -> Estimate:
        """The same values cut from the autograd graph (the state between training iterations)."""
        return Estimate(*(t.detach() for t in self.as_tuple()))

    def as_tuple(self) -> tuple[torch.Tensor, ...]:
        """``(p, d_g, d_r, s, z)``."""
        return self.p, self.d_g, self.d_r, self.s, self.z

    def rows(self, index: torch.Tensor) -> Estimate:
        """The estimates at ``index`` (a (N,) long or (B,) bool tensor over the batch)."""
        return Estimate(*(t[index] for t in self.as_tuple()))


@dataclass
class Update:
    """The network's output: the five updates of supplement B.1, before :func:`apply_update`.

    Attributes:
        p: (B, 3) Δp in the current object frame, in units of the current scale.
        d_g, d_r: (B, 3) axis updates in the current object frame.
        s: (B, 3) positive multiplicative Δs (Softplus). z: (B, Z) additive Δz.
    """

    p: torch.Tensor
    d_g: torch.Tensor
    d_r: torch.Tensor
    s: torch.Tensor
    z: torch.Tensor

    def as_tuple(self) -> tuple[torch.Tensor, ...]:
        """``(p, d_g, d_r, s, z)``."""
        return self.p, self.d_g, self.d_r, self.s, self.z


def apply_update(estimate: Estimate, update: Update) -> Estimate:
    """The update rules of supplement B.1 with the object-frame updates of the authors' public code
    (docs/paper_map.md).

    With ``R`` the current rotation (:meth:`Estimate.rotation`)::

        p   ← p + R (s ⊙ Δp)
        d_g ← normalize(d_g + R Δd_g)
        d_r ← normalize(d_r + R Δd_r)
        s   ← s ⊙ Δs
        z   ← z + Δz

    ``d_r`` is normalised, not re-orthogonalised (as in the paper); :meth:`Estimate.rotation` does
    that. A zero sum normalises to 0, which ``two_axis_to_matrix`` maps to a documented fallback
    axis.

    Args:
        estimate: the current estimate (B, ·). update: the network's (B, ·) output.

    Returns:
        The new estimate (differentiable in both arguments).
    """
    rotation = estimate.rotation()

    def to_world(v: torch.Tensor) -> torch.Tensor:
        return (rotation @ v[..., None])[..., 0]

    return Estimate(
        p=estimate.p + to_world(estimate.s * update.p),
        d_g=F.normalize(estimate.d_g + to_world(update.d_g), dim=-1),
        d_r=F.normalize(estimate.d_r + to_world(update.d_r), dim=-1),
        s=estimate.s * update.s,
        z=estimate.z + update.z,
    )
