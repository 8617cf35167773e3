"""Chamfer-distance speed on the CPU: the exact k-d tree search against the earlier float32 block
search.

    python -m benchmarks.chamfer_speed [--points 30000] [--reference 30000] [--repeats 3] [--threads
                                       1] [--chunk-size 1024] [--with-blocks] [--json OUT]

Both are timed in the same run, on the same clouds, with the same number of threads (``--threads``,
one by default: ``torch.set_num_threads`` for the torch code, which also sets the k-d tree's query
threads):

* **kdtree**: :func:`metrics.functional.chamfer.chamfer_distance` with ``search="kdtree"`` (what
  ``search="auto"`` uses for CPU tensors): ``scipy.spatial.cKDTree`` in float64, exact.
* **old float32 blocks (baseline)**: :func:`old_float32_block_nearest_neighbor_distance`, a copy of
  the search that ``metrics/functional/chamfer.py`` used before (ranking by ``‖g‖² − 2⟨p, g⟩`` in
  the input dtype, exact distance re-checked inside the best block only). It is kept **here only, as
  the timing baseline**; it is wrong on near-duplicate points (``tests/metrics/test_chamfer.py``).
* **blocks** (``--with-blocks``): the new exact block search (``search="blocks"``, float64
  differences), which ``"auto"`` uses on GPUs; on the CPU it is shown for reference only.
* **point-cloud-utils** (when installed: the ``dev`` extra has it):
  ``point_cloud_utils.chamfer_distance`` (its own k-d tree, single-threaded) with
  ``return_index=True``, the squared distances taken from its correspondences so that its Chamfer is
  the same quantity; the torch → numpy conversion is timed, as it is for the project's k-d tree. The
  outside reference users compare with.

Each entry is one bidirectional squared Chamfer distance (``normalize=False``: both
nearest-neighbour searches, the tree builds included), float32 clouds; the median wall-clock seconds
of ``--repeats`` runs after one warm-up run. **ratio** = baseline seconds / that entry's seconds.
**rel. diff. vs exact** is ``|CD − CD_kdtree| / CD_kdtree``. The clouds: ``--points`` samples of the
unit sphere and ``--reference`` samples of a sphere with radius 1 + 0.01·noise (two nearly
coinciding surfaces, as a reconstruction and its ground truth), fixed seed.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable

import numpy as np
import scipy
import torch

from metrics.functional.chamfer import DEFAULT_CHUNK_SIZE, chamfer_distance
from reports.files import write_text_atomic
from reports.tables import markdown_table


def old_float32_block_nearest_neighbor_distance(
    points: torch.Tensor, reference: torch.Tensor, chunk_size: int = DEFAULT_CHUNK_SIZE
) -> torch.Tensor:
    """BASELINE ONLY: the earlier (inexact) block search, kept to time the new search against.

    Ranks candidate blocks by ``‖g‖² − 2⟨p, g⟩`` in the input dtype on clouds centred at the
    reference's bounding-box centre, then picks the neighbour by exact distance within the best
    block only. Among near-duplicate points the ranking's rounding picks wrong blocks; its buffer is
    ``chunk_size × min(chunk_size, M)`` whatever N. Do not use it for results.
    """
    with torch.no_grad():
        centre = (reference.amax(0) + reference.amin(0)) / 2
        queries, candidates = points - centre, reference - centre
        candidates_t = candidates.T.contiguous()
        candidates_sq = candidates.pow(2).sum(-1)
        buffer = points.new_empty(chunk_size * min(chunk_size, len(reference)))
        columns = torch.arange(chunk_size, device=points.device)
        nearest = torch.empty(len(points), dtype=torch.long, device=points.device)
        for start in range(0, len(points), chunk_size):
            block = queries[start : start + chunk_size]
            best = torch.full((len(block),), torch.inf, dtype=block.dtype, device=block.device)
            best_block = torch.zeros(len(block), dtype=torch.long, device=block.device)
            for number, offset in enumerate(range(0, len(reference), chunk_size)):
                width = min(chunk_size, len(reference) - offset)
                ranking = torch.addmm(
                    candidates_sq[offset : offset + width],
                    block,
                    candidates_t[:, offset : offset + width],
                    alpha=-2.0,
                    out=buffer[: len(block) * width].view(len(block), width),
                ).amin(1)
                better = ranking < best
                best = torch.where(better, ranking, best)
                best_block = torch.where(better, number, best_block)
            index = (best_block[:, None] * chunk_size + columns).clamp_max(len(reference) - 1)
            exact = torch.linalg.vector_norm(
                points[start : start + chunk_size, None] - reference[index], dim=-1
            )
            nearest[start : start + chunk_size] = index.gather(1, exact.argmin(1, keepdim=True))[
                :, 0
            ]
    return torch.linalg.vector_norm(points - reference[nearest], dim=-1)


def old_chamfer(
    points: torch.Tensor, reference: torch.Tensor, chunk_size: int = DEFAULT_CHUNK_SIZE
) -> torch.Tensor:
    """BASELINE ONLY: squared bidirectional Chamfer distance with the old search (raw units)."""
    forward = old_float32_block_nearest_neighbor_distance(points, reference, chunk_size)
    backward = old_float32_block_nearest_neighbor_distance(reference, points, chunk_size)
    return forward.pow(2).mean() + backward.pow(2).mean()


def make_clouds(
    num_points: int, num_reference: int, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """float32 samples of the unit sphere and of a sphere with radius 1 + 0.01·noise (module
    docstring)."""
    generator = torch.Generator().manual_seed(seed)

    def sphere(count: int) -> torch.Tensor:
        directions = torch.randn(count, 3, generator=generator, dtype=torch.float64)
        return directions / torch.linalg.vector_norm(directions, dim=-1, keepdim=True)

    reference = sphere(num_reference)
    reference = reference * (
        1 + 0.01 * torch.randn(num_reference, 1, generator=generator, dtype=torch.float64)
    )
    return sphere(num_points).float(), reference.float()


def point_cloud_utils_chamfer(points: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """Squared bidirectional Chamfer distance (raw units) through ``point_cloud_utils``' k-d
    tree."""
    import point_cloud_utils

    a, b = points.numpy(), reference.numpy()
    _, a_to_b, b_to_a = point_cloud_utils.chamfer_distance(a, b, return_index=True)
    squared = np.square(a - b[a_to_b]).sum(1).mean() + np.square(b - a[b_to_a]).sum(1).mean()
    return torch.tensor(float(squared))


def point_cloud_utils_version() -> str | None:
    """The installed ``point_cloud_utils`` version, or None."""
    try:
        from importlib.metadata import PackageNotFoundError, version

        return version("point-cloud-utils")
    except PackageNotFoundError:
        return None


def median_seconds(
    function: Callable[[], torch.Tensor], repeats: int
) -> tuple[float, torch.Tensor]:
    """Median wall-clock seconds of ``repeats`` calls after one warm-up call, and the last
    result."""
    result = function()
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        seconds.append(time.perf_counter() - start)
    return statistics.median(seconds), result


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``), or ``platform.processor()``."""
    try:
        with open("/proc/cpuinfo") as file:
            for line in file:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def run(
    num_points: int,
    num_reference: int,
    repeats: int = 3,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    with_blocks: bool = False,
    seed: int = 0,
) -> dict:
    """Time the searches (module docstring); returns the numbers as a JSON-ready dict."""
    points, reference = make_clouds(num_points, num_reference, seed)
    entries: dict[str, Callable[[], torch.Tensor]] = {
        "kdtree": lambda: chamfer_distance([points], [reference], normalize=False, search="kdtree"),
        "old float32 blocks (baseline)": lambda: old_chamfer(points, reference, chunk_size),
    }
    if with_blocks:
        entries["blocks"] = lambda: chamfer_distance(
            [points], [reference], normalize=False, search="blocks", chunk_size=chunk_size
        )
    pcu_version = point_cloud_utils_version()
    if pcu_version is not None:
        entries["point-cloud-utils"] = lambda: point_cloud_utils_chamfer(points, reference)
    timings = {name: median_seconds(function, repeats) for name, function in entries.items()}
    exact = float(timings["kdtree"][1])
    baseline = timings["old float32 blocks (baseline)"][0]
    pcu_seconds = timings["point-cloud-utils"][0] if pcu_version is not None else None
    return {
        "points": num_points,
        "reference": num_reference,
        "threads": torch.get_num_threads(),
        "chunk_size": chunk_size,
        "repeats": repeats,
        "cpu": cpu_name(),
        "torch": torch.__version__,
        "scipy": scipy.__version__,
        "point_cloud_utils": pcu_version,
        "kdtree_over_point_cloud_utils": None
        if pcu_seconds is None
        else timings["kdtree"][0] / pcu_seconds,
        "results": [
            {
                "search": name,
                "seconds": seconds,
                "ratio": baseline / seconds,
                "chamfer": float(value),
                "relative_difference": abs(float(value) - exact) / exact,
            }
            for name, (seconds, value) in timings.items()
        ],
    }


def report(summary: dict) -> str:
    """The numbers of :func:`run` as a markdown table."""
    lines = [
        f"{summary['points']} × {summary['reference']} points (float32), {summary['threads']} "
        f"thread(s), chunk_size {summary['chunk_size']}, median of {summary['repeats']}; "
        f"{summary['cpu']}; torch {summary['torch']}, scipy {summary['scipy']}",
        *markdown_table(
            ["search", "seconds", "ratio (baseline / this)", "Chamfer", "rel. diff. vs exact"],
            [
                [
                    entry["search"],
                    f"{entry['seconds']:.4f}",
                    f"{entry['ratio']:.1f}",
                    f"{entry['chamfer']:.6e}",
                    f"{entry['relative_difference']:.1e}",
                ]
                for entry in summary["results"]
            ],
        ).splitlines(),
    ]
    if summary["kdtree_over_point_cloud_utils"] is not None:
        lines.append(
            f"k-d tree time / point-cloud-utils {summary['point_cloud_utils']} time: "
            f"{summary['kdtree_over_point_cloud_utils']:.2f}"
        )
    return "\n".join(lines)


def parse_arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.chamfer_speed", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--points", type=int, default=30_000, help="points in the first cloud")
    parser.add_argument("--reference", type=int, default=30_000, help="points in the second cloud")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads, also the k-d tree's workers"
    )
    parser.add_argument(
        "--chunk-size",
        type=int,
        default=DEFAULT_CHUNK_SIZE,
        help="block size of the block searches",
    )
    parser.add_argument(
        "--with-blocks", action="store_true", help="also time the new exact block search"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="also write the numbers to this file")
    args = parser.parse_args(argv)
    if min(args.points, args.reference, args.repeats, args.threads, args.chunk_size) < 1:
        parser.error(
            "--points, --reference, --repeats, --threads and --chunk-size must be positive"
        )
    return args


def main(argv: list[str] | None = None) -> dict:
    """Command-line entry point: prints the table; returns the numbers."""
    args = parse_arguments(argv)
    torch.set_num_threads(args.threads)
    summary = run(
        args.points, args.reference, args.repeats, args.chunk_size, args.with_blocks, args.seed
    )
    print(report(summary))
    if args.json:
        write_text_atomic(args.json, json.dumps(summary, indent=2) + "\n")
    return summary


if __name__ == "__main__":
    main()
