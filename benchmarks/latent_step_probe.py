"""How far does the gradient-informed latent step move the shape before any training?

    python -m benchmarks.latent_step_probe [--checkpoint weights/tiny/transposer_tiny.ckpt]
        [--config configs/transposer_tiny.yaml] [--instances val] [--steps 0,0.03,0.1,0.3]
        [--rotation-errors 0] [--trajectories 16] [--per-chair 1] [--json OUT]

On the first ``--trajectories`` test trajectories of the checkpoint's data (``--config``'s data
settings with those stored in the checkpoint on top; ``--instances val``: the validation
chairs, DeepDDF training shapes whose true latents are known; ``test``: unseen chairs, no latent
error), for each step length η of ``--steps``, the checkpoint's iterations and view curriculum:

* **true pose**: the pose held at the truth, the latent stepped by ``z ← z + η · d`` with ``d`` the
  normalised descent direction of the observation objective
  (:func:`estimation.latent_gradient.latent_descent_direction`) on the active views: what the
  gradient alone does when the pose is right; with ``--rotation-errors`` (degrees) the same at the
  true pose turned by that angle about a random axis (one per trajectory, seeded), to see how the
  rotation error limits it;
* **network pose**: the checkpoint's trained network with the gradient step added, its gate
  untrained (η fixed): what the same step does at the poses the network reaches (η = 0 is the
  network as trained).

It prints, per setting and η, the latent MSE to the true latents after every iteration (raw units),
the translation error T (×10⁻²) and S (squared Chamfer ×10⁻³) after iterations 0, half-way and last,
the latent MSE first and last of the trajectories grouped by their final rotation error, and the S
of the true latents (the floor). 1 thread.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path

import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix
from torch.utils.data import default_collate

from app.demo_stages import checkpoint_data_settings
from datamodules.trajectories import TrajectoryDataModule
from estimation.latent_gradient import latent_descent_direction
from estimation.loop import active_views
from estimation.shape_inference import sample_surface
from geometry.rotations import geodesic_angle
from lightning_modules.transposer_module import TransPoserModule, build_network
from networks.estimate import Estimate
from reports.files import write_text_atomic


def probe_data(
    module: TransPoserModule, settings: dict, instances: str, trajectories: int, per_chair: int = 1
) -> tuple[dict, list[torch.Tensor]]:
    """The first ``trajectories`` test trajectories (``per_chair`` per chair) of the
    :class:`TrajectoryDataModule` with the init arguments ``settings``, and the points on their true
    meshes (as the module's test samples them)."""
    data = TrajectoryDataModule(
        **{**settings, "test_trajectories_per_instance": per_chair, "test_instances": instances}
    )
    data.setup("test")
    if data.num_latents != len(module.latent_table):
        raise ValueError(
            f"the data (num_procedural {settings.get('num_procedural')}) has {data.num_latents} "
            f"DeepDDF training chairs, the checkpoint's DeepDDF {len(module.latent_table)} latents"
        )
    batch = default_collate(
        [data.test_set[i] for i in range(min(trajectories, len(data.test_set)))]
    )
    truth = [
        sample_surface(data.test_mesh(int(i)), module.shape_evaluation.chamfer_points, seed=int(i))
        for i in batch["instance"]
    ]
    return batch, truth


def with_gradient_step(module: TransPoserModule, step: float) -> torch.nn.Module:
    """The module's trained network with the gradient step of length ``step`` added (gate
    untrained)."""
    network, _ = build_network(
        module.mode,
        replace(module.config, latent_gradient_step=step),
        module.deepddf.config.latent_dim,
    )
    missing, unexpected = network.load_state_dict(module.net.state_dict(), strict=False)
    if unexpected or any("latent_step_gate" not in name for name in missing):
        raise RuntimeError(
            f"the checkpoint's network does not match: missing {missing}, unexpected {unexpected}"
        )
    return network.eval()


def turned(rotation: torch.Tensor, degrees: float, seed: int = 0) -> torch.Tensor:
    """(B, 3, 3) ``rotation`` turned by ``degrees`` about a random axis per trajectory (in the
    object frame)."""
    axes = torch.nn.functional.normalize(
        torch.randn(len(rotation), 3, generator=torch.Generator().manual_seed(seed)), dim=-1
    )
    return rotation @ axis_angle_to_rotation_matrix(axes * math.radians(degrees)).to(rotation)


def true_pose_steps(
    module: TransPoserModule, batch: dict, step: float, rotation_error: float = 0.0
) -> list[Estimate]:
    """The estimates of ``z ← z + step · d`` at the true pose (its rotation turned by
    ``rotation_error`` degrees), from the mean latent, per iteration."""
    views = module.views(batch)
    estimate = Estimate.from_pose(
        turned(batch["rotation"], rotation_error),
        batch["scale"],
        batch["translation"],
        module.latent_table.mean(0).expand(len(batch["scale"]), -1),
    )
    estimates = [estimate]
    for t in range(module.schedule.iterations):
        active = active_views(views, t, module.schedule.views_every)
        direction = latent_descent_direction(
            module.deepddf,
            estimate,
            views.depth,
            views.mask,
            views.intrinsics,
            views.cam_to_world,
            active,
        )
        estimate = replace(estimate, z=estimate.z + step * direction)
        estimates.append(estimate)
    return estimates


ROTATION_BINS = (20.0, 60.0)
"""Final rotation errors (degrees) that split the trajectories in :func:`summarise`'s
``by_final_rotation``."""


def summarise(
    module: TransPoserModule, estimates: list[Estimate], batch: dict, truth: list[torch.Tensor]
) -> dict:
    """Latent MSE per iteration, T and S at the first, middle and last iteration, and
    ``by_final_rotation``: the trajectories grouped by their last rotation error (below 20°, 20–60°,
    above; plain geodesic angle), each group's count and latent MSE at the first and last
    iteration."""
    last = len(estimates) - 1
    reported = sorted({0, last // 2, last})
    target = module.target(batch)["latent"]
    with torch.no_grad():
        errors = [(e.z - target).pow(2).mean(-1) for e in estimates]
        angles = torch.rad2deg(geodesic_angle(estimates[-1].rotation(), batch["rotation"]))
        edges = (0.0, *ROTATION_BINS, 180.01)
        groups = {}
        for low, high in zip(edges[:-1], edges[1:], strict=True):
            inside = (angles >= low) & (angles < high)
            if inside.any():
                groups[f"{low:g}-{min(high, 180):g} deg"] = {
                    "trajectories": int(inside.sum()),
                    "latent_mse_first_last": [
                        round(float(errors[0][inside].mean()), 4),
                        round(float(errors[-1][inside].mean()), 4),
                    ],
                }
        return {
            "latent_mse": [round(float(e.mean()), 4) for e in errors],
            "T": {
                t: round(
                    float((estimates[t].p - batch["translation"]).pow(2).sum(-1).mean()) * 100, 3
                )
                for t in reported
            },
            "S": {
                t: round(float(module.shape_error(estimates[t].z, truth).nanmean()) * 1e3, 2)
                for t in reported
            },
            "by_final_rotation": groups,
        }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", default="weights/tiny/transposer_tiny.ckpt")
    parser.add_argument(
        "--config",
        default="configs/transposer_tiny.yaml",
        help="the data settings under the checkpoint's stored ones",
    )
    parser.add_argument("--instances", choices=("val", "test"), default="val")
    parser.add_argument("--steps", default="0,0.03,0.1,0.3", help="comma-separated step lengths η")
    parser.add_argument(
        "--rotation-errors",
        default="0",
        help="comma-separated rotation errors (degrees) of the true-pose setting",
    )
    parser.add_argument("--trajectories", type=int, default=16)
    parser.add_argument("--per-chair", type=int, default=1, help="test trajectories per chair")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    module = TransPoserModule.load_from_checkpoint(args.checkpoint, map_location="cpu").eval()
    settings = checkpoint_data_settings(Path(args.config), Path(args.checkpoint))
    batch, truth = probe_data(module, settings, args.instances, args.trajectories, args.per_chair)
    report = {
        "checkpoint": args.checkpoint,
        "instances": args.instances,
        "trajectories": len(truth),
    }
    if args.instances == "val":
        with torch.no_grad():
            report["S_true_latent"] = round(
                float(module.shape_error(module.target(batch)["latent"], truth).nanmean()) * 1e3, 2
            )
    for step in (float(s) for s in args.steps.split(",")):
        with torch.no_grad():
            network_estimates = estimate_with(
                module, with_gradient_step(module, step) if step > 0 else module.net, batch
            )
        settings = [
            (
                f"true pose{f' turned {float(angle):g} deg' if float(angle) else ''}",
                true_pose_steps(module, batch, step, float(angle)),
            )
            for angle in args.rotation_errors.split(",")
        ]
        for setting, estimates in (*settings, ("network pose", network_estimates)):
            report[f"{setting}, eta {step}"] = summarise(module, estimates, batch, truth)
            print(f"{setting}, eta {step}: {report[f'{setting}, eta {step}']}", flush=True)
    if args.json:
        write_text_atomic(args.json, json.dumps(report, indent=1) + "\n")
    print(json.dumps(report, indent=1))
    return report


def estimate_with(
    module: TransPoserModule, network: torch.nn.Module, batch: dict
) -> list[Estimate]:
    """The module's fixed-initial-estimate test run with ``network`` in place of its own."""
    trained, module.net = module.net, network
    try:
        return module.run(batch, fixed=True, iterations=module.schedule.iterations).estimates
    finally:
        module.net = trained


if __name__ == "__main__":
    main()
