"""Does TransPoser learn the shape latent? The latent error per iteration while the tiny network
trains.

    python -m benchmarks.latent_learning [--mode transposer|baseline_ma] [--initial-pose
        true|random] [--lambda-z 1] [--synthetic-fraction 0] [--epochs 20] [--eval-every 5] [--lr
        3e-4] [--update per-iteration|per-batch] [--latent-head-lr LR] [--freeze-pose]
        [--deepddf-checkpoint weights/tiny/deepddf_tiny.ckpt] [--num-procedural 128] [--json OUT]

A diagnostic for the shape error S that no TransPoser run has lowered (docs/benchmarks.md). It
trains the tiny network (``configs/transposer_tiny.yaml``'s sizes, 6 iterations, 3 views of 64²) the
way :class:`~lightning_modules.transposer_module.TransPoserModule` does — loss after every
iteration, one Adam step each — but can start every trajectory at its **true pose**
(``--initial-pose true``; the latent is still the mean training latent), so that only the latent is
left to learn, and can weight the latent term (``--lambda-z``) and replace trajectories by
latent-mixed DeepDDF shapes (``--synthetic-fraction``, :mod:`estimation.synthetic_shapes`). Every
``--eval-every`` epochs it prints the mean squared error of the estimated latent to the true one
(raw units) after iterations 0 (the mean latent), 2, 4 and 6, in eval mode, on: the training chairs
(their epoch-0 trajectories; also in train mode, "train_batch_statistics": BatchNorm then normalises
with each batch of 4's own statistics, as in training), the validation chairs (DeepDDF training
shapes TransPoser never sees), and the validation chairs' trajectories re-rendered as latent-mixed
DeepDDF shapes ("synthetic"; mixing partners: the training chairs). A network that learns the latent
lowers these below iteration 0; one that does not leaves them at or above it.

Three switches test the explanations of docs/benchmarks.md ("Why S does not move"):

* ``--update per-batch``: the losses of all iterations of a batch are back-propagated into one
  gradient and Adam takes ONE step per batch (TransPoserModule and the paper: one step per
  iteration). Tests whether the per-iteration steps on the same trajectories make the Δz head chase
  the latest batch.
* ``--latent-head-lr``: the Δz head (``update_heads.mlps["z"]``) gets its own Adam learning rate.
* ``--freeze-pose``: the pose heads (Δp, Δd_g, Δd_r, Δs) are not trained and keep their identity
  initialisation (Δp = Δd = 0, Δs = 1: only Δz is applied) and the pose loss weights are 0. With
  ``--initial-pose true`` the renders then stay aligned with the observations at every iteration.

1 thread; 15 epochs (28 training chairs, batches of 4) took 14–24 min with two or three such jobs on
2 cores.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import torch
from torch.utils.data import default_collate

from datamodules.trajectories import TrajectoryDataModule
from estimation.synthetic_shapes import synthetic_shape_views
from estimation.transposer_losses import transposer_loss
from lightning_modules.transposer_module import TransPoserModule
from networks.estimate import Estimate
from networks.transposer_config import TINY_TRANSPOSER
from reports.files import write_text_atomic

REPORTED_ITERATIONS = (0, 2, 4, 6)


def true_pose(batch: dict[str, torch.Tensor], latent: torch.Tensor) -> Estimate:
    """The batch's true pose with ``latent``: (B, Z), or (Z,) for every trajectory."""
    return Estimate.from_pose(
        batch["rotation"],
        batch["scale"],
        batch["translation"],
        latent.expand(len(batch["scale"]), -1),
    )


def latent_errors(
    module: TransPoserModule,
    items: list[dict],
    synthetic: bool,
    batch_size: int = 7,
    batch_statistics: bool = False,
) -> list[float]:
    """Mean squared latent error after each of REPORTED_ITERATIONS on ``items`` (no gradient): in
    eval mode, or with ``batch_statistics`` in train mode — BatchNorm normalising with each batch's
    own statistics, as in training (batches of 4 there) — with the running statistics put back
    afterwards."""
    module.net.train(batch_statistics)
    saved = [buffer.clone() for buffer in module.net.buffers()]
    generator = torch.Generator().manual_seed(0)
    errors = []
    for start in range(0, len(items), batch_size):
        batch = default_collate(items[start : start + batch_size])
        target, views = module.target(batch)["latent"], module.views(batch)
        with torch.no_grad():
            if synthetic:
                truth = true_pose(batch, target)
                views, target, _ = synthetic_shape_views(
                    module.deepddf, views, truth, module.mixing_latents(), 1.0, generator=generator
                )
            estimates = module.run(
                batch, fixed=True, iterations=module.schedule.iterations, views=views
            ).estimates
        errors.append(
            torch.stack([(estimates[t].z - target).pow(2).mean(-1) for t in REPORTED_ITERATIONS], 1)
        )
    for buffer, value in zip(module.net.buffers(), saved, strict=True):
        buffer.copy_(value)
    module.net.train()
    return [round(float(value), 5) for value in torch.cat(errors).mean(0)]


POSE_HEADS = ("p", "d_g", "d_r", "s")


def freeze_pose_heads(module: TransPoserModule) -> None:
    """Only Δz is applied: the pose heads keep their identity initialisation (not trained) and the
    pose loss weights are 0."""
    for name in POSE_HEADS:
        module.net.update_heads.mlps[name].requires_grad_(False)
    module.weights = replace(module.weights, p=0.0, g=0.0, r=0.0, s=0.0)


def parameter_groups(network: torch.nn.Module, latent_head_lr: float | None) -> list[dict]:
    """Adam's parameter groups: the Δz head at ``latent_head_lr`` (None: the common rate), the
    rest."""
    trainable = [p for p in network.parameters() if p.requires_grad]
    if latent_head_lr is None:
        return [{"params": trainable}]
    latent_head = {id(p) for p in network.update_heads.mlps["z"].parameters()}
    return [
        {"params": [p for p in trainable if id(p) not in latent_head]},
        {"params": [p for p in trainable if id(p) in latent_head], "lr": latent_head_lr},
    ]


def main(argv: list[str] | None = None) -> list[dict]:
    args = parse_arguments(argv)
    torch.set_num_threads(1)
    torch.manual_seed(0)
    data = TrajectoryDataModule(
        category="chair",
        num_procedural=args.num_procedural,
        image_size=64,
        views_per_trajectory=3,
        val_fraction=0.25,
        val_trajectories_per_instance=1,
    )
    data.setup("fit")
    module = TransPoserModule(
        args.deepddf_checkpoint,
        network=replace(TINY_TRANSPOSER, dropout=0.0),
        mode=args.mode,
        iterations=6,
        crop_size=64,
        lr=args.lr,
        lambda_z=args.lambda_z,
        synthetic_shape_fraction=args.synthetic_fraction,
    )
    module.training_rows = torch.as_tensor(data.training_latent_rows)
    if args.initial_pose == "true":
        module.initial_estimate = lambda batch, fixed: true_pose(batch, module.latent_table.mean(0))
    if args.freeze_pose:
        freeze_pose_heads(module)
    optimizer = torch.optim.Adam(parameter_groups(module.net, args.latent_head_lr), lr=args.lr)
    train_items = [data.train_set[i] for i in range(len(data.train_set))]
    val_items = [data.val_set[i] for i in range(len(data.val_set))]
    records, started = [], time.perf_counter()
    per_iteration = args.update == "per-iteration"
    for epoch in range(args.epochs):
        order = torch.randperm(len(data.train_set)).tolist()
        for start in range(0, len(order), 4):
            batch = default_collate([data.train_set[(i, epoch)] for i in order[start : start + 4]])
            target, views, _ = module.training_inputs(batch)

            def step(t: int, estimate: Estimate, target: dict = target) -> None:
                if per_iteration:
                    optimizer.zero_grad()
                transposer_loss(estimate, target, module.weights)["loss"].backward()
                if per_iteration:
                    optimizer.step()

            optimizer.zero_grad()
            module.run(
                batch,
                fixed=False,
                iterations=module.schedule.iterations,
                on_iteration=step,
                views=views,
            )
            # the iterations' estimates are detached between iterations: one sum of grads
            if not per_iteration:
                optimizer.step()
        if (epoch + 1) % args.eval_every == 0 or epoch + 1 == args.epochs:
            record = {
                "epoch": epoch,
                "seconds": round(time.perf_counter() - started),
                "train": latent_errors(module, train_items, False),
                "train_batch_statistics": latent_errors(
                    module, train_items, False, batch_size=4, batch_statistics=True
                ),
                "val": latent_errors(module, val_items, False),
                "val_synthetic": latent_errors(module, val_items, True),
            }
            records.append(record)
            print(json.dumps(record), flush=True)
    if args.json:
        write_text_atomic(
            args.json,
            json.dumps(
                {"arguments": vars(args), "iterations": REPORTED_ITERATIONS, "records": records},
                indent=1,
            )
            + "\n",
        )
    return records


def parse_arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", choices=("transposer", "baseline_ma"), default="transposer")
    parser.add_argument("--initial-pose", choices=("true", "random"), default="true")
    parser.add_argument("--lambda-z", type=float, default=1.0)
    parser.add_argument("--synthetic-fraction", type=float, default=0.0)
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--eval-every", type=int, default=5)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--update", choices=("per-iteration", "per-batch"), default="per-iteration")
    parser.add_argument("--latent-head-lr", type=float, default=None)
    parser.add_argument("--freeze-pose", action="store_true")
    parser.add_argument("--deepddf-checkpoint", default="weights/tiny/deepddf_tiny.ckpt")
    parser.add_argument("--num-procedural", type=int, default=128)
    parser.add_argument("--json", default=None)
    return parser.parse_args(argv)


if __name__ == "__main__":
    main()
