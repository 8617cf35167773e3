"""Two real processes (gloo, FileStore rendezvous) give the same metric values as one process."""

import math
import time

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from scipy.spatial.transform import Rotation

from metrics import AlignmentAccuracy, ChamferDistance, RotationError, ScaleError, TranslationError
from metrics.functional.shape_accuracy import ShapeThresholds
from metrics.shape_accuracy import ShapeAccuracy

N = 7  # split unevenly: rank 0 gets 4 samples, rank 1 gets 3
SPLIT = (0, 4, N)
LABELS = ["__SYM_NONE", "__SYM_ROTATE_UP_2", "__SYM_ROTATE_UP_4", "__SYM_ROTATE_UP_INF"] * 2
CATIDS = ["03001627", "04379243", "03001627", "03337140", "02747177", "03001627", "04379243"]


def _data() -> dict:
    """(prediction, ground truth) pairs: poses near their ground truth, so that some fit; clouds of
    varied size."""
    generator = torch.Generator().manual_seed(0)
    target = Rotation.random(N, random_state=0)
    noise = Rotation.from_rotvec(0.15 * torch.randn(N, 3, generator=generator).numpy())
    translation = torch.randn(N, 3, generator=generator)
    scale = 0.8 + 0.4 * torch.rand(2, N, 3, generator=generator)
    sizes = torch.randint(5, 40, (2, N), generator=generator)
    return {
        "rotation": tuple(
            torch.from_numpy(r.as_matrix()).float() for r in (target * noise, target)
        ),
        "translation": (translation + 0.1 * torch.randn(N, 3, generator=generator), translation),
        "scale": (scale[0], scale[1]),
        "clouds": tuple([torch.rand(int(n), 3, generator=generator) for n in row] for row in sizes),
    }


def _metrics() -> dict:
    return {
        "rotation_mean": RotationError(),
        "rotation_none": RotationError(degrees=True, reduction="none"),
        "translation_mse": TranslationError(),
        "translation_median": TranslationError(kind="euclidean", reduction="median"),
        "scale_ratio": ScaleError(kind="ratio", reduction="median"),
        "chamfer": ChamferDistance(f_score_threshold=0.1),
        "chamfer_none": ChamferDistance(squared=False, reduction="none"),
        "alignment": AlignmentAccuracy(),
        "shape": ShapeAccuracy(ShapeThresholds(distance=0.25)),
    }


def _evaluate(start: int, stop: int) -> dict:
    """Update every metric with samples [start, stop) in two batches, then compute."""
    data, metrics = _data(), _metrics()
    middle = (start + stop) // 2
    for lo, hi in ((start, middle), (middle, stop)):
        pred = {key: data[key][0][lo:hi] for key in ("translation", "rotation", "scale")}
        target = {key: data[key][1][lo:hi] for key in ("translation", "rotation", "scale")}
        metrics["rotation_mean"].update(pred["rotation"], target["rotation"], LABELS[lo:hi])
        metrics["rotation_none"].update(pred["rotation"], target["rotation"], LABELS[lo:hi])
        for name in ("translation_mse", "translation_median"):
            metrics[name].update(pred["translation"], target["translation"])
        metrics["scale_ratio"].update(pred["scale"], target["scale"])
        for name in ("chamfer", "chamfer_none"):
            metrics[name].update(data["clouds"][0][lo:hi], data["clouds"][1][lo:hi])
        metrics["alignment"].update(pred, target, CATIDS[lo:hi], LABELS[lo:hi])
        metrics["shape"].update(data["clouds"][0][lo:hi], data["clouds"][1][lo:hi], CATIDS[lo:hi])
    return {name: metric.compute() for name, metric in metrics.items()}


def _worker(rank: int, world_size: int, store: str, out: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{store}", rank=rank, world_size=world_size)
    try:
        torch.save(_evaluate(SPLIT[rank], SPLIT[rank + 1]), f"{out}.{rank}")
    finally:
        dist.destroy_process_group()


def test_two_processes_equal_one(tmp_path):
    out = str(tmp_path / "result")
    workers = mp.start_processes(
        _worker, args=(2, str(tmp_path / "store"), out), nprocs=2, join=False, start_method="fork"
    )
    deadline = time.monotonic() + 60
    while not workers.join(timeout=1):
        if time.monotonic() > deadline:
            for process in workers.processes:
                process.kill()
            pytest.fail("the two DDP workers did not finish within 60 s")
    expected = _evaluate(0, N)
    assert 0 < float(expected["alignment"]["instance_average"]) < 1
    for rank in range(2):
        result = torch.load(f"{out}.{rank}")
        assert result.keys() == expected.keys()
        for name in expected:
            torch.testing.assert_close(
                result[name], expected[name], equal_nan=True, msg=f"rank {rank}: {name}"
            )
    assert expected["rotation_none"].shape == (N,) and not math.isnan(
        float(expected["chamfer"]["f_score"])
    )
    # the sync of both counts is exercised
    assert 0 < float(expected["shape"]["instance_average"]) < 1
