"""Ground-truth DeepDDF latents for CAD models: fit the frozen DeepDDF to renderings of each CAD,
cached on disk.

Real-data fine-tuning (the paper's supplement, "Details of Experiments with Real Data") supervises
the latent with "latent codes of DeepDDF ... computed by fitting DeepDDF nonlinearly to the CAD
models". Here a CAD's canonical mesh (bbox-centred, unit diagonal) is rendered from the six
octahedron viewpoints on the unit sphere (the views DeepDDF's training used: 60° field of view,
looking at the origin) and the latent is inferred from all six at once
(:func:`estimation.shape_inference.infer_latent`, supplement A.4's objective, from the mean latent).

The cache (:class:`CadLatentCache`) keeps one small file per CAD under
``<folder>/<DeepDDF fingerprint>/<catid>_<id_cad>.pt``: the fingerprint
(:func:`deepddf_fingerprint`) is a hash of the DeepDDF's weights, so a re-run with the same DeepDDF
reuses every fit, another DeepDDF gets its own folder, and a file fitted with other settings is
refitted.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import trimesh

from estimation.shape_inference import OCTAHEDRON_DIRECTIONS, infer_latent, sphere_cameras
from networks.deepddf import DeepDDF
from shapes.rendering import DepthNormalRenderer


@dataclass(frozen=True)
class CadFitSettings:
    """How a CAD's latent is fitted: image size and field of view of the six views, Adam steps and
    rate, and supplement A.4's weights (λ_d, λ_r)."""

    image_size: int = 64
    fov_degrees: float = 60.0
    steps: int = 200
    lr: float = 1e-3
    lambda_depth: float = 10.0
    lambda_latent: float = 1.0


def deepddf_fingerprint(model: DeepDDF) -> str:
    """16 hex digits of the SHA-256 of the DeepDDF's weights (names, shapes and float32 values in
    order)."""
    digest = hashlib.sha256()
    for name, tensor in model.state_dict().items():
        digest.update(name.encode())
        digest.update(str(tuple(tensor.shape)).encode())
        digest.update(tensor.detach().to("cpu", torch.float32).contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


def render_octahedron_views(
    mesh: trimesh.Trimesh, settings: CadFitSettings, renderer: DepthNormalRenderer | None = None
) -> dict[str, torch.Tensor]:
    """The canonical mesh seen from the six octahedron viewpoints at distance 1, looking at the
    origin.

    Returns ``depth`` (6, H, W) z-depth (0 = background), ``mask`` (6, H, W) bool, ``intrinsics``
    (6, 3, 3) and ``cam_to_obj`` (6, 4, 4) camera → canonical object frame (OpenCV axes), with H = W
    = ``settings.image_size``.
    """
    size = settings.image_size
    renderer = renderer or DepthNormalRenderer(size, size)
    intrinsics, poses = sphere_cameras(size, settings.fov_degrees, OCTAHEDRON_DIRECTIONS.double())
    intrinsics, poses = intrinsics.float(), poses.float()
    views = [renderer.render(mesh, intrinsics.numpy(), pose.numpy()) for pose in poses]
    return {
        "depth": torch.stack([torch.from_numpy(v.depth) for v in views]).float(),
        "mask": torch.stack([torch.from_numpy(v.mask) for v in views]),
        "intrinsics": intrinsics.expand(len(views), 3, 3).clone(),
        "cam_to_obj": poses,
    }


def fit_cad_latent(
    model: DeepDDF,
    mesh: trimesh.Trimesh,
    initial_latent: torch.Tensor,
    settings: CadFitSettings = CadFitSettings(),
    renderer: DepthNormalRenderer | None = None,
) -> torch.Tensor:
    """(Z,) the latent that makes the frozen DeepDDF reproduce ``mesh`` (canonical frame) in the six
    views, started from ``initial_latent`` (Z,) (the mean training latent)."""
    views = render_octahedron_views(mesh, settings, renderer)
    device = initial_latent.device
    latent = infer_latent(
        model,
        initial_latent[None],
        views["depth"][None].to(device),
        views["mask"][None].to(device),
        views["intrinsics"][None].to(device),
        views["cam_to_obj"][None].to(device),
        settings.steps,
        settings.lr,
        settings.lambda_depth,
        settings.lambda_latent,
    )
    return latent[0]


class CadLatentCache:
    """Fitted CAD latents of one DeepDDF on disk (module docstring).

    Args:
        folder: the cache root (created when needed).
        model: the frozen DeepDDF; its :func:`deepddf_fingerprint` names the subfolder.
        settings: the fit settings; a cached file with other settings is refitted.
    """

    def __init__(
        self, folder: str | Path, model: DeepDDF, settings: CadFitSettings = CadFitSettings()
    ):
        self.model, self.settings = model, settings
        self.folder = Path(folder) / deepddf_fingerprint(model)
        self.fitted = self.reused = 0

    def path(self, key: str) -> Path:
        """The file of CAD ``key`` (``"<catid>_<id_cad>"``)."""
        return self.folder / f"{key}.pt"

    def latent(
        self,
        key: str,
        mesh: trimesh.Trimesh,
        initial_latent: torch.Tensor,
        renderer: DepthNormalRenderer | None = None,
    ) -> torch.Tensor:
        """(Z,) CAD ``key``'s latent: read from the cache when fitted before with these settings,
        else fitted (:func:`fit_cad_latent`) and written atomically (a temporary file renamed into
        place)."""
        path = self.path(key)
        if path.is_file():
            saved = torch.load(path, map_location="cpu", weights_only=True)
            if saved.get("settings") == asdict(self.settings):
                self.reused += 1
                return saved["latent"].to(initial_latent)
        latent = fit_cad_latent(self.model, mesh, initial_latent, self.settings, renderer)
        self.folder.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f"{path.name}.partial")
        torch.save({"latent": latent.cpu(), "settings": asdict(self.settings)}, partial)
        os.replace(partial, path)
        self.fitted += 1
        return latent
