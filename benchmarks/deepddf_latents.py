"""Do a DeepDDF's learned latents carry shape? Three measurements on one checkpoint's training
chairs.

    python -m benchmarks.deepddf_latents --checkpoint outputs/deepddf_tiny/checkpoints/last.ckpt
        [--shapes 40] [--fusion-size 48] [--points 3000] [--json OUT]

1. **Displacement**: mean ‖z − z₀‖ over the latent table against the mean ‖z₀‖ of the initial codes
   (``initial_latents``, kept in the checkpoint since they were recorded; "not recorded" otherwise).
2. **The latent PCA against the generator's parameters** (procedural shapes only): 5-fold
   cross-validated R² of a linear regression from the latents' first 8 principal components to each
   numeric parameter every training shape has (seat width, back height, ...) and to each categorical
   parameter's indicator columns, against the same regression from the initial codes (the control:
   codes that carry no shape score ≈ 0 or below).
3. **The floor S**: the squared Chamfer distance (×10⁻³, normalised by the bbox diagonal;
   TransPoser's S) of DeepDDF's 6-view fused shape to the true mesh, at each training shape's own
   latent and at the mean latent (TransPoser's initial shape), over the first ``--shapes`` training
   shapes. Latents that carry shape give a clearly lower S at the true latent; the ratio is
   reported.

Runs on one thread; the fused clouds take ≈ 0.3 s per shape at 48².
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import torch

from datamodules.contracts import latent_table_identity
from estimation.shape_inference import fuse_point_cloud, sample_surface
from lightning_modules.deepddf_module import DeepDDFModule
from metrics.functional.chamfer import chamfer_distance
from reports.files import write_text_atomic
from reports.tables import markdown_table
from shapes.furniture import sample_params
from shapes.sources import ProceduralSource

S_SCALE = 1e-3


def displacement(latents: torch.Tensor, initial: torch.Tensor | None) -> dict:
    """``{"mean_displacement", "mean_initial_norm", "ratio"}`` of (N, Z) latents from their initial
    codes."""
    if initial is None:
        return {"recorded": False}
    moved = float((latents - initial).norm(dim=-1).mean())
    norm = float(initial.norm(dim=-1).mean())
    return {
        "recorded": True,
        "mean_displacement": moved,
        "mean_initial_norm": norm,
        "ratio": moved / norm,
    }


def parameter_table(params: list[dict]) -> dict[str, np.ndarray]:
    """``{column: (N,) values}``: each numeric parameter every dict has, and ``name=value``
    indicator columns of each string parameter every dict has (one column for a two-valued one;
    constant columns dropped)."""
    shared = set.intersection(*(set(p) for p in params))
    columns = {}
    for name in sorted(shared):
        values = [p[name] for p in params]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            columns[name] = np.asarray(values, dtype=np.float64)
        elif all(isinstance(v, str) for v in values):
            levels = sorted(set(values))
            for level in levels[:1] if len(levels) == 2 else levels:
                columns[f"{name}={level}"] = np.asarray(
                    [v == level for v in values], dtype=np.float64
                )
    return {name: column for name, column in columns.items() if np.ptp(column) > 0}


def cross_validated_r2(
    features: np.ndarray, target: np.ndarray, components: int = 8, folds: int = 5
) -> float:
    """R² of a linear regression from the first ``components`` principal components of the features
    (PCA fitted on each training fold) to ``target``, predicted on the held-out folds: 1 − Σ(y − ŷ)²
    / Σ(y − ȳ)², pooled over the folds (N rows, deterministic fold assignment). Features unrelated
    to the target score ≈ 0 or below."""
    order = np.random.default_rng(0).permutation(len(target))
    predicted = np.empty_like(target)
    for fold in range(folds):
        held = order[fold::folds]
        kept = np.setdiff1d(order, held)
        mean = features[kept].mean(0)
        _, _, axes = np.linalg.svd(features[kept] - mean, full_matrices=False)
        basis = axes[:components].T

        def design(
            rows: np.ndarray, basis: np.ndarray = basis, mean: np.ndarray = mean
        ) -> np.ndarray:
            return np.hstack([(features[rows] - mean) @ basis, np.ones((len(rows), 1))])

        weights, *_ = np.linalg.lstsq(design(kept), target[kept], rcond=None)
        predicted[held] = design(held) @ weights
    return float(1.0 - ((target - predicted) ** 2).sum() / ((target - target.mean()) ** 2).sum())


def readout(latents: torch.Tensor, initial: torch.Tensor | None, params: list[dict]) -> dict:
    """``{column: {"learned": R², "initial": R²}}`` for :func:`parameter_table`'s columns."""
    table = parameter_table(params)
    rows = {}
    for name, column in table.items():
        rows[name] = {"learned": round(cross_validated_r2(latents.double().numpy(), column), 3)}
        if initial is not None:
            rows[name]["initial"] = round(cross_validated_r2(initial.double().numpy(), column), 3)
    return rows


def floor_s(module: DeepDDFModule, source, count: int, fusion_size: int, points: int) -> dict:
    """S (×10⁻³) of the fused shape at each of the first ``count`` training shapes' latents and at
    the mean."""
    latents = module.latents.weight.detach()
    count = min(count, len(latents))
    truth = [sample_surface(source.mesh(i), points, seed=i) for i in range(count)]
    mean = latents.mean(0, keepdim=True).expand(count, -1)

    def s_values(codes: torch.Tensor) -> list[float]:
        clouds = fuse_point_cloud(module.network, codes, fusion_size)
        return [
            math.nan if len(cloud) == 0 else float(chamfer_distance([cloud], [target])) / S_SCALE
            for cloud, target in zip(clouds, truth, strict=True)
        ]

    own, at_mean = s_values(latents[:count]), s_values(mean)
    own_mean, mean_mean = float(np.nanmean(own)), float(np.nanmean(at_mean))
    return {
        "shapes": count,
        "S_true_latent": own_mean,
        "S_mean_latent": mean_mean,
        "ratio": own_mean / mean_mean,
        "empty_true_latent": int(np.isnan(own).sum()),
        "empty_mean_latent": int(np.isnan(at_mean).sum()),
    }


def training_source(checkpoint: str) -> ProceduralSource:
    """The checkpoint's training shapes, rebuilt from its datamodule hyper-parameters (procedural
    only), checked against the latent table's recorded identity."""
    saved = torch.load(checkpoint, map_location="cpu", weights_only=True)
    data = saved.get("datamodule_hyper_parameters") or {}
    if data.get("source") != "procedural" and data.get("shapenet_root"):
        raise ValueError(
            f"{checkpoint}: trained on ShapeNet ({data.get('shapenet_root')}); this benchmark "
            "reads the procedural generator's parameters"
        )
    source = ProceduralSource(
        data.get("category", "chair"),
        data["num_procedural"],
        seed=data.get("seed", 0),
        split="train",
    )
    recorded = saved["hyper_parameters"].get("data_identity")
    identity = latent_table_identity(source.category, list(source.keys))
    if recorded is not None and recorded != identity:
        raise ValueError(
            f"{checkpoint}: latents belong to {recorded}, the rebuilt training shapes are "
            f"{identity}"
        )
    return source


def table(result: dict) -> str:
    """Markdown: how far the latents moved, the S they give against the mean latent, and the
    cross-validated R² of each generator parameter from the learned latents and from their initial
    codes (the control), from :func:`main`'s result."""
    moved = result["displacement"]
    floor = result["floor"]
    rows = [
        [
            "latents moved (‖z − z₀‖ / ‖z₀‖)",
            f"{moved['ratio']:.2f}" if moved["recorded"] else "not recorded",
            "0",
        ],
        [
            f"S at the true / the mean latent (×10⁻³, {floor['shapes']} training shapes)",
            f"{floor['S_true_latent']:.2f} / {floor['S_mean_latent']:.2f} = {floor['ratio']:.2f}",
            "—",
        ],
    ]
    rows += [
        [
            f"R² of {name}",
            f"{r2['learned']:.2f}",
            f"{r2['initial']:.2f}" if "initial" in r2 else "—",
        ]
        for name, r2 in result["readout_r2"].items()
    ]
    return markdown_table(["", "learned latents", "initial codes (control)"], rows)


def main(argv: list[str] | None = None) -> dict:
    args = parse_arguments(argv)
    torch.set_num_threads(1)
    module = DeepDDFModule.load_from_checkpoint(args.checkpoint, map_location="cpu").eval()
    source = training_source(args.checkpoint)
    latents = module.latents.weight.detach()
    initial = module.initial_latents
    params = [sample_params(source.category, index, source.seed) for index in source.indices]
    result = {
        "checkpoint": args.checkpoint,
        "latents": list(latents.shape),
        "displacement": displacement(latents, initial),
        "readout_r2": readout(latents, initial, params),
        "floor": floor_s(module, source, args.shapes, args.fusion_size, args.points),
    }
    print(json.dumps(result, indent=1))
    if args.json:
        write_text_atomic(args.json, json.dumps(result, indent=1) + "\n")
    return result


def parse_arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="outputs/deepddf_tiny/checkpoints/last.ckpt")
    parser.add_argument("--shapes", type=int, default=40)
    parser.add_argument("--fusion-size", type=int, default=48)
    parser.add_argument("--points", type=int, default=3000)
    parser.add_argument("--json", default=None)
    return parser.parse_args(argv)


if __name__ == "__main__":
    main()
