"""The synthetic scene of the TransPoser speed benchmark: untrained networks of the paper's or the
tiny sizes, cameras on an arc around an object, DeepDDF's own rendering as the observations and a
perturbed initial estimate. Frames: the object-centred scene frame (+Y up); world = the first
camera, as in training."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch

from estimation.loop import Views
from geometry.cameras import intrinsics_from_fov, look_at
from geometry.rotations import rotation_about_y
from geometry.transforms import decompose_sim3, invert_affine, sim3_matrix
from networks.deepddf import DeepDDF
from networks.deepddf_config import PAPER_DEEPDDF, TINY_DEEPDDF, DeepDDFConfig
from networks.deepddf_rendering import render_depth
from networks.estimate import Estimate
from networks.transposer import TransPoser
from networks.transposer_config import PAPER_TRANSPOSER, TINY_TRANSPOSER, TransPoserConfig

NETWORKS: dict[str, tuple[TransPoserConfig, DeepDDFConfig]] = {
    "paper": (PAPER_TRANSPOSER, PAPER_DEEPDDF),
    "tiny": (TINY_TRANSPOSER, TINY_DEEPDDF),
}
FOV_DEGREES = 50.0
CAMERA_DISTANCE = 1.5
ARC_DEGREES = 90.0
ELEVATION_DEGREES = 20.0
PERTURBATION = {"rotation_degrees": 30.0, "scale": 1.1, "translation": 0.1}


def build_networks(
    name: str, device: torch.device, seed: int = 0, latent_gradient_step: float = 0.0
) -> tuple[TransPoser, DeepDDF]:
    """Untrained TransPoser and DeepDDF of the named sizes, eval mode, on ``device``; the
    TransPoser's ``latent_dim`` is set to DeepDDF's, and its ``latent_gradient_step`` to the
    argument (0: the paper's)."""
    transposer_config, deepddf_config = NETWORKS[name]
    torch.manual_seed(seed)
    deepddf = DeepDDF(deepddf_config)
    network = TransPoser(
        replace(
            transposer_config,
            latent_dim=deepddf_config.latent_dim,
            latent_gradient_step=latent_gradient_step,
        )
    )
    return network.to(device).eval(), deepddf.to(device).eval()


def scene_camera_poses(count: int) -> torch.Tensor:
    """(K, 4, 4) OpenCV ``T_scene_cam`` of ``count`` cameras on an arc around the object (at the
    origin of the object-centred scene frame, +Y up), ``CAMERA_DISTANCE`` from it, looking at it."""
    angles = torch.deg2rad(torch.linspace(0.0, ARC_DEGREES, count))
    elevation = torch.tensor(math.radians(ELEVATION_DEGREES))
    eyes = CAMERA_DISTANCE * torch.stack(
        [
            elevation.cos() * angles.sin(),
            elevation.sin().expand_as(angles),
            elevation.cos() * angles.cos(),
        ],
        dim=-1,
    )
    return look_at(eyes, torch.zeros_like(eyes))


def true_estimate(world_from_scene: torch.Tensor, latent: torch.Tensor) -> Estimate:
    """(1, ·) estimate in the world frame of an object at the scene origin with identity rotation
    and unit scale: ``T_world_obj = world_from_scene`` (4, 4, rigid); ``latent`` (1, Z)."""
    rotation, scale, translation = decompose_sim3(world_from_scene[None])
    return Estimate.from_pose(rotation, scale, translation, latent)


def perturbed(estimate: Estimate, latent: torch.Tensor) -> Estimate:
    """The estimate turned by ``PERTURBATION['rotation_degrees']`` about its own up axis, its scale
    and translation changed by ``PERTURBATION``, with ``latent`` (B, Z) instead of its own."""
    turn = rotation_about_y(torch.tensor(math.radians(PERTURBATION["rotation_degrees"])))
    rotation = estimate.rotation() @ turn.to(estimate.p)
    return Estimate.from_pose(
        rotation,
        estimate.s * PERTURBATION["scale"],
        estimate.p + PERTURBATION["translation"],
        latent,
    )


def camera_to_object_poses(estimate: Estimate, cam_to_world: torch.Tensor) -> torch.Tensor:
    """(K, 4, 4) ``T_obj_cam`` of (K, 4, 4) ``T_world_cam`` for a (1, ·) estimate."""
    pose = sim3_matrix(estimate.rotation(), estimate.s, estimate.p)  # (1, 4, 4) T_world_obj
    return invert_affine(pose) @ cam_to_world


def observed_views(
    deepddf: DeepDDF,
    truth: Estimate,
    cam_to_world: torch.Tensor,
    intrinsics: torch.Tensor,
    size: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """DeepDDF's (K, H, W) z-depth and mask at the (1, ·) ``truth`` for (K, 4, 4) cameras, (K, 3, 3)
    ``K``.

    Raises:
        ValueError: if a view's mask is empty (the loop's ``mask_box`` needs every observed mask).
    """
    count = cam_to_world.shape[0]
    with torch.inference_mode():
        rendered = render_depth(
            deepddf,
            truth.z.expand(count, -1),
            intrinsics,
            camera_to_object_poses(truth, cam_to_world),
            size,
            size,
        )
    empty = (~rendered.mask.flatten(1).any(dim=1)).nonzero().flatten().tolist()
    if empty:
        raise ValueError(f"DeepDDF's rendering at the true estimate is empty in views {empty}")
    return rendered.depth, rendered.mask


@dataclass
class Scene:
    """The benchmark's input: ``views`` (B, K, ·) and the (B, ·) ``initial`` estimate."""

    views: Views
    initial: Estimate


def synthetic_scene(deepddf: DeepDDF, views: int, size: int, batch: int, seed: int = 0) -> Scene:
    """``batch`` copies of one trajectory of ``views`` views of ``size``² pixels (see the module
    docstring), on DeepDDF's device."""
    device = next(deepddf.parameters()).device
    generator = torch.Generator().manual_seed(seed)
    true_latent, initial_latent = (
        0.1 * torch.randn(2, deepddf.config.latent_dim, generator=generator)
    ).to(device)
    scene_from_camera = scene_camera_poses(views).to(device)
    world_from_scene = invert_affine(scene_from_camera[0])  # world = the first camera
    cam_to_world = world_from_scene @ scene_from_camera  # (K, 4, 4), the first one the identity
    truth = true_estimate(world_from_scene, true_latent[None])
    intrinsics = intrinsics_from_fov(FOV_DEGREES, size, size).to(device).expand(views, 3, 3)
    depth, mask = observed_views(deepddf, truth, cam_to_world, intrinsics, size)

    def copies(tensor: torch.Tensor) -> torch.Tensor:
        return tensor[None].expand(batch, *tensor.shape).contiguous()

    observed = Views(
        copies(depth),
        copies(mask),
        copies(intrinsics),
        copies(cam_to_world),
        torch.ones(batch, views, dtype=torch.bool, device=device),
    )
    initial = perturbed(truth, initial_latent[None])
    return Scene(
        observed, Estimate(*(t.expand(batch, -1).contiguous() for t in initial.as_tuple()))
    )
