"""ShapeNetCore v2 models brought into the canonical object frame.

Layout: ``<root>/<synset_id>/<model_id>/models/model_normalized.obj``. ShapeNet's normalisation
(``(orig − centroid) / diag(orig bbox)``) leaves a unit bbox diagonal but centres the model on its
centroid, not its bbox; the canonical frame here is bbox-centred. :func:`load_model` therefore
returns the mesh ``x_canonical = (x_normalized − center) · scale_factor``, where ``center`` is the
bbox centre in ``model_normalized`` coordinates (Scan2CAD's ``center``) and ``scale_factor`` (≈ 1)
makes the diagonal exactly 1. Axes are kept: +Y up, −Z front.

Meshes are not assumed watertight or consistently wound (the renderer does not need either).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

logger = logging.getLogger(__name__)

MODEL_FILE = Path("models") / "model_normalized.obj"


@dataclass(frozen=True)
class ShapeNetModel:
    """A ShapeNet model in the canonical frame.

    Attributes:
        synset_id: 8-digit category id, e.g. ``"03001627"`` (chair).
        model_id: the model's folder name.
        path: the OBJ file read.
        mesh: the canonical mesh (bbox-centred, unit bbox diagonal).
        center: (3,) bbox centre of the ``model_normalized`` mesh (Scan2CAD's ``center``).
        scale_factor: factor applied after re-centring to make the diagonal exactly 1.
    """

    synset_id: str
    model_id: str
    path: Path
    mesh: trimesh.Trimesh
    center: np.ndarray
    scale_factor: float

    @property
    def key(self) -> str:
        return f"shapenet/{self.synset_id}/{self.model_id}"


def model_path(root: str | Path, synset_id: str, model_id: str) -> Path:
    """``<root>/<synset_id>/<model_id>/models/model_normalized.obj``."""
    return Path(root) / synset_id / model_id / MODEL_FILE


def list_models(root: str | Path, synset_id: str) -> list[str]:
    """Sorted model ids of a synset that have a ``model_normalized.obj``; others are skipped with a
    warning.

    Raises:
        FileNotFoundError: if ``<root>/<synset_id>`` is not a folder.
    """
    folder = Path(root) / synset_id
    if not folder.is_dir():
        raise FileNotFoundError(f"ShapeNet synset folder not found: {folder}")
    model_ids = []
    for entry in sorted(folder.iterdir()):
        if not entry.is_dir():
            continue
        if (entry / MODEL_FILE).is_file():
            model_ids.append(entry.name)
        else:
            logger.warning("skipping %s: no %s", entry, MODEL_FILE)
    return model_ids


def load_model(root: str | Path, synset_id: str, model_id: str) -> ShapeNetModel:
    """Read one model and bring it into the canonical frame.

    Raises:
        FileNotFoundError: the OBJ file is missing (the message names it).
        ValueError: the file cannot be parsed, has no faces, or has non-finite or degenerate
            vertices.
    """
    path = model_path(root, synset_id, model_id)
    if not path.is_file():
        raise FileNotFoundError(f"ShapeNet model file not found: {path}")
    try:
        loaded = trimesh.load(
            path, file_type="obj", force="mesh", process=False, skip_materials=True
        )
    except Exception as error:  # trimesh raises many types for malformed files
        raise ValueError(f"cannot parse ShapeNet OBJ {path}: {error}") from error
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError(f"ShapeNet OBJ {path} has no triangle faces")
    mesh = trimesh.Trimesh(loaded.vertices, loaded.faces, process=False)
    mesh.remove_unreferenced_vertices()
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if not np.isfinite(vertices).all():
        raise ValueError(f"ShapeNet OBJ {path}: vertex positions contain NaN or inf")
    low, high = vertices.min(0), vertices.max(0)
    diagonal = float(np.linalg.norm(high - low))
    if diagonal <= 0:
        raise ValueError(f"ShapeNet OBJ {path}: all vertices coincide (zero bounding box)")
    if abs(diagonal - 1.0) > 0.01:
        logger.warning(
            "%s: bbox diagonal %.4f, expected 1 for model_normalized; rescaling", path, diagonal
        )
    center = (low + high) / 2.0
    scale_factor = 1.0 / diagonal
    canonical = trimesh.Trimesh((vertices - center) * scale_factor, mesh.faces, process=False)
    return ShapeNetModel(synset_id, model_id, path, canonical, center, scale_factor)
