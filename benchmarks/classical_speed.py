"""Time per iteration: TransPoser's learned update against classical optimisation through the same
DeepDDF.

    python -m benchmarks.classical_speed [--networks tiny|paper] [--size 64] [--views 3]
        [--iterations 6] [--batch 4] [--crop-size 64] [--repeats 2] [--threads 1] [--device
        cpu|cuda] [--json OUT]

The paper's claim: TransPoser 0.06 s per iteration against ELLIPSDF's 0.75 s for its first SGD step
(~10×). All methods run in one process on the same input:
:func:`benchmarks.synthetic_scene.synthetic_scene` (``--batch`` copies of one trajectory, world =
the first camera, a perturbed initial estimate) and the same untrained networks (speed does not
depend on the weights). TransPoser: :func:`estimation.loop. estimate_shape_and_pose` under
``torch.inference_mode``. Classical (:mod:`estimation.classical`): Adam at lr 0.01 with 8 steps per
iteration on every pixel (``configs/classical_adam_tiny.yaml``) and on 256 pixels per view;
Levenberg–Marquardt with 2 steps per iteration on 256 pixels per view
(``configs/classical_lm_tiny.yaml``). Each method's best of ``--repeats`` runs; reported per
iteration per trajectory and as a ratio to TransPoser. On ``--device cuda`` every timed run starts
and ends with ``torch.cuda.synchronize()``.
"""

from __future__ import annotations

import argparse
import json

import torch

from benchmarks.synthetic_scene import build_networks, synthetic_scene
from benchmarks.timing import machine_description, timed_on
from estimation.classical import ClassicalSettings, optimise_shape_and_pose
from estimation.loop import estimate_shape_and_pose
from reports.files import write_text_atomic
from reports.tables import markdown_table

METHODS = {
    "Adam, 8 steps, every pixel": ClassicalSettings(
        "adam", steps_per_iteration=8, pixels_per_view=None
    ),
    "Adam, 8 steps, 256 px/view": ClassicalSettings(
        "adam", steps_per_iteration=8, pixels_per_view=256
    ),
    "LM, 2 steps, 256 px/view": ClassicalSettings("lm", steps_per_iteration=2, pixels_per_view=256),
}


def main(argv: list[str] | None = None) -> dict:
    args = parse_arguments(argv)
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    network, deepddf = build_networks(args.networks, device)
    scene = synthetic_scene(deepddf, args.views, args.size, args.batch)
    per_trajectory_iteration = args.iterations * args.batch

    def transposer() -> None:
        with torch.inference_mode():
            estimate_shape_and_pose(
                network, deepddf, scene.views, scene.initial, args.iterations, 2, args.crop_size
            )

    runs = {"TransPoser": transposer}
    for name, settings in METHODS.items():
        runs[name] = lambda settings=settings: optimise_shape_and_pose(
            deepddf, scene.views, scene.initial, args.iterations, 2, settings
        )
    seconds = {
        name: min(timed_on(device, run) for _ in range(args.repeats)) / per_trajectory_iteration
        for name, run in runs.items()
    }
    result = {
        "machine": machine_description(),
        "arguments": vars(args),
        "seconds_per_iteration_per_trajectory": seconds,
        "ratio_to_transposer": {
            name: value / seconds["TransPoser"] for name, value in seconds.items()
        },
    }
    for name, value in seconds.items():
        print(f"{name:<28} {value:8.4f} s   {result['ratio_to_transposer'][name]:6.1f}x")
    if args.json:
        write_text_atomic(args.json, json.dumps(result, indent=1) + "\n")
    return result


def table(result: dict) -> str:
    """Markdown: seconds per iteration per trajectory of each method and its ratio to
    TransPoser's, from :func:`main`'s result."""
    return markdown_table(
        ["method", "s per iteration per trajectory", "× TransPoser"],
        [
            [name, f"{seconds:.4f}", f"{result['ratio_to_transposer'][name]:.1f}×"]
            for name, seconds in result["seconds_per_iteration_per_trajectory"].items()
        ],
    )


def parse_arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--networks", choices=("tiny", "paper"), default="tiny")
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--views", type=int, default=3)
    parser.add_argument("--iterations", type=int, default=6)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--crop-size", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: no CUDA device")
    return args


if __name__ == "__main__":
    main()
