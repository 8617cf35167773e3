"""TransPoser inference speed per iteration, split into DeepDDF rendering, backbone, transformer and
the rest.

    python -m benchmarks.transposer_speed [--networks paper tiny] [--size 128] [--views 5]
                                          [--iterations 10] [--batch 1] [--repeats 3] [--device
                                          cpu|cuda|auto] [--threads T] [--crop-size 128] [--clock
                                          wall|cpu] [--square-gemm N] [--latent-gradient-steps 0
                                          [0.1]] [--json OUT]

The paper's figure is 0.06 s per iteration on an RTX 2080 Ti (5 views, 128² images, 10 iterations).

One estimate = :func:`estimation.loop.estimate_shape_and_pose` with ``--iterations``
iterations, a view added every ``views_every = 2`` iterations (the loop's default: iteration t
renders and encodes the first ``min(1 + t // 2, K)`` views, so 10 iterations of 5 views are
1+1+2+2+3+3+4+4+5+5 = 30 view-iterations, not 50) and ``--crop-size``² crops, under
``torch.inference_mode``, on ``--batch`` copies of one synthetic trajectory. The networks are
untrained (seed 0; speed does not depend on the weights), in eval mode; TransPoser's config gets
DeepDDF's latent size (``dataclasses.replace``).

The trajectory: ``--views`` cameras 1.5 units from the object on a 90° arc 20° above it, looking at
it (:func:`geometry.cameras.look_at`, OpenCV), ``intrinsics_from_fov(50°, size, size)``; world = the
first camera (its ``cam_to_world`` is the identity). The observed depth and mask (B, K, H, W) are
DeepDDF's own rendering at a "true" estimate (identity rotation in the object-centred scene frame,
scale 1, a latent 0.1·N(0, 1)), so every mask is non-empty (an untrained DeepDDF hits nearly every
ray that enters its unit sphere, which at 1.5 units fills the 50° view: the boxes are the whole
image); the initial estimate is that pose turned by 30° about the object's up axis, its scale × 1.1,
its translation + 0.1 on each world axis, and another 0.1·N(0, 1) latent. (An untrained TransPoser
returns the identity update, so the estimate stays there; no part of the loop's cost depends on the
values: rendering queries DeepDDF at every pixel, hit or not, and the crops are resampled to
``--crop-size``² whatever the box.)

What is timed (``--clock wall`` by default; ``cpu``: this process's CPU time, meaningful with
``--threads 1`` only), on CUDA with ``torch.cuda.synchronize()`` before and after every timed
region:

* **total**: the whole :func:`estimate_shape_and_pose` call.
* **DeepDDF rendering**: the loop's ``"rendering"`` sections (:data:`estimation.loop.SECTIONS`,
  timed through the ``sections`` argument of :func:`estimate_shape_and_pose`): the
  :func:`networks.deepddf_rendering.render_depth` call of :func:`~estimation.loop.prepare_step`,
  i.e. f_d, ray generation, sphere intersection and f_mlp for all pixels of all active views (one
  call per iteration, the active views batched).
* **backbone**: ``network.features`` (:class:`networks.view_features.ViewFeatures`: gathering the
  valid views' 3 images, ResNet-18 on 3·N_valid crops, scattering the features back), timed by a
  forward pre-hook and a forward hook on that module.
* **transformer+heads**: the loop's ``"network"`` sections (the network's forward call) minus the
  backbone: input checks, token projections and ``W_PE``, encoder, decoder queries and layers,
  pooling and the five heads.
* **latent gradient**: with ``--latent-gradient-steps`` above 0 (not in the paper,
  docs/latent_update.md), the loop's ``"latent_gradient"`` sections:
  :func:`estimation.latent_gradient.latent_descent_direction` (a backward pass through DeepDDF on a
  quarter of the active views' rays); 0 s for the paper's network. Each network is measured once per
  listed step length, so the row with 0 is the baseline of the same run.
* **rest**: total minus the four: the surface maps (observed and predicted), their difference, the
  crops, the box and viewing condition, ``apply_update``, the guards (:mod:`estimation.guards`: the
  observed points' box and the clamps) and the loop's bookkeeping.

One warm-up estimate, then ``--repeats`` timed ones. **s/estimate** is the total of the repeat with
the median total (the lower median for an even count) and **s/iteration** that divided by the
iterations (a mean over iterations with 1 to K views); the shares are that repeat's split. **GEMM
GFLOP/s**: the rate of one ``--square-gemm``³ fp32 matrix product
(``benchmarks.timing.square_gemm_rate`` on the CPU; the same on the GPU with synchronisation),
measured right before and right after each timed estimate (their geometric mean; the median over
repeats), so that a time measured under other processes' load can be read against the machine's rate
at that moment: ``s/iteration × GEMM GFLOP/s`` (the JSON's ``gemm_gflop_per_iteration``) is the
number of GEMM-GFLOP one iteration costs and moves less with the load than the seconds do.

Shapes: B trajectories, K views, H = W = ``--size`` pixels, crops ``--crop-size``²; Z latent size.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import json
import math
import statistics
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field

import torch

from benchmarks.synthetic_scene import NETWORKS, Scene, build_networks, synthetic_scene
from benchmarks.timing import (
    CLOCKS,
    machine_description,
    now,
    set_clock,
    square_gemm_rate,
    synchronizer,
    timed,
)
from estimation import loop as estimation_loop
from estimation.loop import estimate_shape_and_pose
from networks.deepddf import DeepDDF
from networks.transposer import TransPoser
from reports.files import write_text_atomic
from reports.tables import markdown_table

VIEWS_EVERY = inspect.signature(estimate_shape_and_pose).parameters["views_every"].default  # 2
PAPER_GPU_SECONDS_PER_ITERATION = 0.06
"""The paper's figure for one iteration on an RTX 2080 Ti."""
PARTS = ("rendering", "backbone", "transformer_heads", "latent_gradient", "rest")
PART_TITLES = {
    "rendering": "DeepDDF rendering",
    "backbone": "backbone",
    "transformer_heads": "transformer+heads",
    "latent_gradient": "latent gradient",
    "rest": "rest",
}


# ------------------------------------------------------------------------------------------ timing


class PartTimers:
    """Per-call seconds of DeepDDF rendering, the backbone and the whole TransPoser forward.

    Rendering and the forward call are the loop's own sections: pass :meth:`section` as the
    ``sections`` argument of :func:`estimate_shape_and_pose` (the names are
    :data:`estimation.loop.SECTIONS`). The backbone is timed by a forward pre-hook and a forward
    hook on ``network.features``, registered while :meth:`active` (removed on exit). Nothing of the
    loop or the networks is replaced. On CUDA every timed region starts and ends with
    ``torch.cuda.synchronize()``.
    """

    CALLS = ("rendering", "backbone", "network", "latent_gradient")
    SECTIONS = ("rendering", "network", "latent_gradient")
    """The loop's sections that are timed; :data:`estimation.loop.SECTIONS` must name them."""

    def __init__(self, network: TransPoser, device: torch.device):
        missing = set(self.SECTIONS) - set(estimation_loop.SECTIONS)
        if missing:
            raise RuntimeError(
                f"estimation.loop.SECTIONS {estimation_loop.SECTIONS} lacks {sorted(missing)}"
            )
        self.network = network
        self.synchronize = synchronizer(device)
        self.seconds: dict[str, list[float]] = {name: [] for name in self.CALLS}
        self._backbone_starts: list[float] = []

    @contextlib.contextmanager
    def section(self, name: str) -> Iterator[None]:
        """The ``sections`` factory: times the loop's section ``name`` (other names are not
        timed)."""
        if name not in self.SECTIONS:
            yield
            return
        self.synchronize()
        start = now()
        yield
        self.synchronize()
        self.seconds[name].append(now() - start)

    def _backbone_started(self, module: torch.nn.Module, inputs: tuple) -> None:
        self.synchronize()
        self._backbone_starts.append(now())

    def _backbone_finished(
        self, module: torch.nn.Module, inputs: tuple, output: torch.Tensor
    ) -> None:
        self.synchronize()
        self.seconds["backbone"].append(now() - self._backbone_starts.pop())

    @contextlib.contextmanager
    def active(self) -> Iterator[PartTimers]:
        """The backbone hooks are registered inside."""
        features = self.network.features
        handles = [
            features.register_forward_pre_hook(self._backbone_started),
            features.register_forward_hook(self._backbone_finished),
        ]
        try:
            yield self
        finally:
            for handle in handles:
                handle.remove()

    def check(self, iterations: int) -> None:
        """Raises RuntimeError unless every part was timed once per iteration (a section the loop no
        longer enters, or a backbone the network no longer calls, would otherwise read as 0 s); the
        latent gradient only for a network with the gradient step, never otherwise."""
        counts = {name: len(seconds) for name, seconds in self.seconds.items()}
        expected = {name: iterations for name in self.CALLS}
        if self.network.config.latent_gradient_step == 0:
            expected["latent_gradient"] = 0
        if counts != expected:
            raise RuntimeError(f"timed calls per part {counts}, expected {expected}")

    def split(self, total: float) -> dict[str, float]:
        """Seconds of each of :data:`PARTS` within an estimate that took ``total`` seconds."""
        rendering, backbone, network, gradient = (sum(self.seconds[name]) for name in self.CALLS)
        return {
            "rendering": rendering,
            "backbone": backbone,
            "transformer_heads": max(network - backbone, 0.0),
            "latent_gradient": gradient,
            "rest": max(total - rendering - network - gradient, 0.0),
        }


def run_estimate(
    network: TransPoser,
    deepddf: DeepDDF,
    scene: Scene,
    iterations: int,
    crop_size: int,
    sections: estimation_loop.Sections = estimation_loop.no_sections,
) -> None:
    """One estimate under ``torch.inference_mode``, synchronised on CUDA; ``sections``: the
    loop's."""
    with torch.inference_mode():
        estimate_shape_and_pose(
            network,
            deepddf,
            scene.views,
            scene.initial,
            iterations=iterations,
            views_every=VIEWS_EVERY,
            crop_size=crop_size,
            sections=sections,
        )
    synchronizer(scene.views.depth.device)()


def gemm_rate(device: torch.device, size: int, repeats: int = 3) -> float:
    """GFLOP/s of one ``size``³ fp32 product on ``device`` (median of ``repeats``, after a
    warm-up)."""
    if device.type == "cpu":
        return square_gemm_rate(torch.float32, size, repeats)
    synchronize = synchronizer(device)
    x, w = (torch.randn(size, size, device=device) for _ in range(2))

    def product() -> None:
        x @ w.T
        synchronize()

    with torch.inference_mode():
        product()
        seconds = statistics.median([timed(product) for _ in range(repeats)])
    return 2 * size**3 / seconds / 1e9


def active_views(views: int, iterations: int) -> list[int]:
    """Views per trajectory the loop renders and encodes at each iteration: ``min(1 + t // 2,
    K)``."""
    return [min(1 + t // VIEWS_EVERY, views) for t in range(iterations)]


@dataclass
class Repeat:
    """One timed estimate: ``total`` seconds, its :data:`PARTS` split, the per-call seconds of
    :class:`PartTimers` and the GEMM rate around it."""

    total: float
    parts: dict[str, float]
    call_seconds: dict[str, list[float]]
    gemm_gflops: float


def timed_estimate(
    network: TransPoser,
    deepddf: DeepDDF,
    scene: Scene,
    iterations: int,
    crop_size: int,
    square_gemm: int,
) -> Repeat:
    """One estimate timed by :class:`PartTimers`, with the GEMM rate measured right before and
    after.

    Raises:
        RuntimeError: if a part was not timed once per iteration (:meth:`PartTimers.check`).
    """
    device = scene.views.depth.device
    before = gemm_rate(device, square_gemm)
    timers = PartTimers(network, device)
    with timers.active():
        synchronizer(device)()
        total = timed(
            lambda: run_estimate(network, deepddf, scene, iterations, crop_size, timers.section)
        )
    after = gemm_rate(device, square_gemm)
    timers.check(iterations)
    return Repeat(total, timers.split(total), timers.seconds, math.sqrt(before * after))


@dataclass
class Result:
    """One configuration's row; seconds are those of the median repeat (see the module
    docstring)."""

    network: str
    size: int
    views: int
    iterations: int
    batch: int
    crop_size: int
    device: str
    threads: int
    clock: str
    seconds_per_iteration: float
    seconds_per_estimate: float
    fractions: dict[str, float]
    seconds_per_iteration_parts: dict[str, float]
    gemm_gflops: float
    gemm_gflop_per_iteration: float
    calls: dict[str, int]
    active_views: list[int]
    call_seconds: dict[str, list[float]] = field(default_factory=dict)
    all_seconds: list[float] = field(default_factory=list)
    all_gemm_gflops: list[float] = field(default_factory=list)


def summarize(
    name: str, scene: Scene, iterations: int, crop_size: int, clock: str, repeats: list[Repeat]
) -> Result:
    """The :class:`Result` of ``repeats``: the split of the repeat with the median total."""
    totals = [r.total for r in repeats]
    median = repeats[totals.index(statistics.median_low(totals))]
    batch, views, size = scene.views.depth.shape[:3]
    parts_total = sum(median.parts.values())
    gemm = statistics.median([r.gemm_gflops for r in repeats])
    return Result(
        network=name,
        size=size,
        views=views,
        iterations=iterations,
        batch=batch,
        crop_size=crop_size,
        device=str(scene.views.depth.device),
        threads=torch.get_num_threads(),
        clock=clock,
        seconds_per_iteration=median.total / iterations,
        seconds_per_estimate=median.total,
        fractions={k: v / parts_total for k, v in median.parts.items()},
        seconds_per_iteration_parts={k: v / iterations for k, v in median.parts.items()},
        gemm_gflops=gemm,
        gemm_gflop_per_iteration=median.total / iterations * gemm,
        calls={k: len(v) for k, v in median.call_seconds.items()},
        active_views=active_views(views, iterations),
        call_seconds=median.call_seconds,
        all_seconds=totals,
        all_gemm_gflops=[r.gemm_gflops for r in repeats],
    )


def measure(
    name: str,
    network: TransPoser,
    deepddf: DeepDDF,
    scene: Scene,
    iterations: int = 10,
    crop_size: int = 128,
    repeats: int = 3,
    square_gemm: int = 1024,
    clock: str = "wall",
) -> Result:
    """One warm-up estimate, then ``repeats`` timed ones (``clock``: the name :func:`set_clock` was
    given)."""
    run_estimate(network, deepddf, scene, iterations, crop_size)
    timed_repeats = [
        timed_estimate(network, deepddf, scene, iterations, crop_size, square_gemm)
        for _ in range(repeats)
    ]
    return summarize(name, scene, iterations, crop_size, clock, timed_repeats)


def benchmark(
    name: str,
    size: int = 128,
    views: int = 5,
    iterations: int = 10,
    batch: int = 1,
    repeats: int = 3,
    crop_size: int = 128,
    device: str = "cpu",
    square_gemm: int = 1024,
    clock: str = "wall",
    latent_gradient_step: float = 0.0,
) -> Result:
    """Build the named networks (with ``latent_gradient_step``) and the synthetic scene on
    ``device`` and :func:`measure` them; the result is named ``<name>`` or ``<name> + latent step
    <η>``."""
    network, deepddf = build_networks(
        name, torch.device(device), latent_gradient_step=latent_gradient_step
    )
    scene = synthetic_scene(deepddf, views, size, batch)
    label = name if latent_gradient_step == 0 else f"{name} + latent step {latent_gradient_step:g}"
    return measure(
        label, network, deepddf, scene, iterations, crop_size, repeats, square_gemm, clock
    )


# ----------------------------------------------------------------------------------------- report


def format_table(results: list[Result]) -> str:
    """The markdown table of the module docstring, one row per result."""
    iterations = sorted({r.iterations for r in results})
    header = ["network", "size", "views", "s/iteration"]
    header += [f"s/estimate ({'/'.join(map(str, iterations))} it.)"]
    header += [f"{PART_TITLES[p]} %" for p in PARTS] + ["GEMM GFLOP/s"]
    rows = [
        [
            r.network,
            f"{r.size}²",
            r.views,
            f"{r.seconds_per_iteration:.3g}",
            f"{r.seconds_per_estimate:.3g}",
            *(f"{r.fractions[p]:.1%}" for p in PARTS),
            f"{r.gemm_gflops:.3g}",
        ]
        for r in results
    ]
    return markdown_table(header, rows).rstrip("\n")


def format_details(result: Result) -> str:
    """Per-iteration seconds of each timed call of one result (the growth with the active views)."""
    calls = " ".join(
        f"{k}: {', '.join(f'{s * 1e3:.3g}' for s in v)} ms;"
        for k, v in result.call_seconds.items()
        if v
    )
    return (
        f"  {result.network} {result.size}², active views per iteration {result.active_views} (× "
        f"batch {result.batch}); {calls} GEMM-GFLOP per iteration "
        f"{result.gemm_gflop_per_iteration:.3g}"
    )


def resolve_device(name: str) -> str:
    """``auto`` → ``cuda`` if available, else ``cpu``."""
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return name


def parse_arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--networks", nargs="+", choices=sorted(NETWORKS), default=["paper", "tiny"]
    )
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--views", type=int, default=5)
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--crop-size", type=int, default=128)
    parser.add_argument("--device", choices=["cpu", "cuda", "auto"], default="auto")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument(
        "--clock",
        choices=sorted(CLOCKS),
        default="wall",
        help="cpu: process CPU time instead of wall time (CPU with --threads 1 only)",
    )
    parser.add_argument(
        "--square-gemm",
        type=int,
        default=None,
        help="size of the reference fp32 GEMM (default 1024 on the CPU, 4096 on CUDA)",
    )
    parser.add_argument(
        "--latent-gradient-steps",
        type=float,
        nargs="+",
        default=[0.0],
        help="measure each network with each gradient-informed latent step length (0: the paper's)",
    )
    parser.add_argument("--json", help="also write the results to this file")
    args = parser.parse_args(argv)
    args.device = resolve_device(args.device)
    if args.device == "cuda" and args.clock == "cpu":
        parser.error("--clock cpu does not time GPU work; use --clock wall with --device cuda")
    if args.square_gemm is None:
        args.square_gemm = 4096 if args.device == "cuda" else 1024
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_arguments(argv)
    torch.set_num_threads(args.threads)
    set_clock(args.clock)
    print(machine_description())
    if args.device == "cuda":
        print(f"GPU: {torch.cuda.get_device_name()}")
    print(
        f"{args.device}; {args.views} views of {args.size}², {args.iterations} iterations (a view "
        f"every {VIEWS_EVERY}), batch {args.batch}, crops {args.crop_size}²; {args.repeats} "
        f"repeats (median); {args.clock} clock; reference GEMM {args.square_gemm}³ fp32; paper: "
        f"{PAPER_GPU_SECONDS_PER_ITERATION} s per iteration on an RTX 2080 Ti\n"
    )
    results = []
    for name, step in (
        (name, step) for name in args.networks for step in args.latent_gradient_steps
    ):
        result = benchmark(
            name,
            args.size,
            args.views,
            args.iterations,
            args.batch,
            args.repeats,
            args.crop_size,
            args.device,
            args.square_gemm,
            args.clock,
            step,
        )
        results.append(result)
        print(
            f"  {result.network}: {result.seconds_per_iteration:.3g} s/iteration (estimates: "
            f"{', '.join(f'{s:.3g} s' for s in result.all_seconds)})",
            flush=True,
        )
    print()
    print(format_table(results))
    print(
        "\nShares of the median estimate's time (module docstring: rendering = render_depth, "
        "backbone = network.features, transformer+heads = the rest of network.forward, latent "
        "gradient = the gradient-informed latent step's direction, rest = surface maps, crops, "
        "viewing condition, update). GEMM GFLOP/s: a square fp32 product right before and after "
        "each estimate. Per-call milliseconds of the median estimate:"
    )
    for result in results:
        print(format_details(result))
    if args.json:
        write_text_atomic(
            args.json,
            json.dumps(
                {
                    "machine": machine_description(),
                    "arguments": vars(args),
                    "results": [asdict(r) for r in results],
                },
                indent=1,
            )
            + "\n",
        )


if __name__ == "__main__":
    main()
