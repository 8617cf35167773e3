"""DataLoaders for datasets that render in ``__getitem__``."""

from __future__ import annotations

from torch.utils.data import DataLoader, Dataset


def rendering_loader(dataset: Dataset, batch_size: int, num_workers: int, **kwargs) -> DataLoader:
    """A DataLoader whose workers (if any) are spawned and kept: EGL contexts do not survive
    ``fork`` (docs/rendering.md), and each spawned worker makes its GL context once."""
    return DataLoader(
        dataset,
        batch_size=batch_size,
        num_workers=num_workers,
        multiprocessing_context="spawn" if num_workers else None,
        persistent_workers=num_workers > 0,
        **kwargs,
    )
