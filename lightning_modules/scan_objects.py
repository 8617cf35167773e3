"""What an estimation module does differently on real scans, i.e. on data implementing
:class:`datamodules.contracts.ScanObjectsData` (:class:`datamodules.scan2cad.Scan2CADDataModule`):

- **the start** is observed, not drawn around the truth (B.4, real data: the first frame's masked
  points, a random yaw about the floor normal, the category's bounding-box diagonal;
  :class:`estimation.starts.ObservedStart`);
- **each object's target latent** is DeepDDF fitted to its CAD (:mod:`estimation.cad_latents`,
  cached under the data's ``cad_latent_dir``), since a scanned object has no row in DeepDDF's
  latent table.

The data decides; the module's settings stay those of a synthetic run.
"""

from __future__ import annotations

from pathlib import Path

import torch

from datamodules.contracts import ScanObjectsData, implements
from estimation.cad_latents import CadFitSettings, CadLatentCache
from estimation.initial_estimate import INITIAL_DIAGONAL_METRES
from estimation.starts import ObservedStart
from networks.deepddf import DeepDDF


def is_scan_objects(data) -> bool:
    """Whether ``data`` is real-scan data (it implements ``ScanObjectsData``; checked without
    evaluating its properties)."""
    return data is not None and implements(data, ScanObjectsData)


def observed_start(data, seed: int) -> ObservedStart:
    """The real-data start of ``data``'s category, each object's yaw seeded by ``seed``."""
    return ObservedStart(INITIAL_DIAGONAL_METRES[data.category], seed)


def fitted_cad_latents(
    deepddf: DeepDDF, data, mean_latent: torch.Tensor
) -> tuple[torch.Tensor, str]:
    """(C, Z) DeepDDF's latent of each of ``data``'s CADs (row order of ``data.cad_keys``), fitted
    from ``mean_latent`` by ``data.cad_fit_steps`` Adam steps or read from the cache, and a line
    saying how many were fitted and reused."""
    cache = CadLatentCache(
        Path(data.cad_latent_dir), deepddf, CadFitSettings(steps=data.cad_fit_steps)
    )
    latents = [
        cache.latent(key, data.cad_mesh(row), mean_latent) for row, key in enumerate(data.cad_keys)
    ]
    stacked = (
        torch.stack(latents).to(mean_latent)
        if latents
        else mean_latent.new_zeros(0, mean_latent.shape[-1])
    )
    return stacked, f"CAD latents: {cache.fitted} fitted, {cache.reused} from {cache.folder}"
