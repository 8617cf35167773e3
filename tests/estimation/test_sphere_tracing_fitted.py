"""The sphere tracer on a fitted shape: the shipped tiny DeepSDF (weights/tiny/) traced at a
training chair's own latent against pyrender's depth of that chair's mesh, from two viewpoints on
the unit sphere."""

from pathlib import Path

import pytest
import torch

from estimation.sdf_shape_inference import DEEPSDF_TRACING
from estimation.shape_inference import sphere_cameras
from estimation.sphere_tracing import trace_depth
from lightning_modules.deepsdf_module import load_deepsdf
from shapes.rendering import DepthNormalRenderer
from shapes.sources import ProceduralSource

DEEPSDF = Path(__file__).resolve().parents[2] / "weights" / "tiny" / "deepsdf_tiny.ckpt"
SIZE = 48


@pytest.mark.parametrize("row", [0, 5])
def test_the_traced_depth_of_a_fitted_deepsdf_matches_the_meshs(row):
    network, latents, identity = load_deepsdf(DEEPSDF)
    assert identity["instances"] == 106  # configs/deepsdf_tiny.yaml: 128 procedural chairs, seed 0
    # latent row = training instance
    mesh = ProceduralSource("chair", 128, seed=0, split="train").mesh(row)
    intrinsics, poses = sphere_cameras(
        SIZE, directions=torch.tensor([[0.6, 0.5, -0.9], [-0.3, 0.4, 0.8]])
    )
    renderer = DepthNormalRenderer(SIZE, SIZE)
    for pose in poses:
        with torch.no_grad():
            traced = trace_depth(
                network.sdf_of(latents[row]), intrinsics, pose, SIZE, SIZE, DEEPSDF_TRACING
            )
        reference = renderer.render(mesh, intrinsics.double().numpy(), pose.double().numpy())
        mask, depth = torch.from_numpy(reference.mask), torch.from_numpy(reference.depth).float()
        both = traced.mask & mask
        # measured 0.76-0.88 IoU and 2.6-4.1e-3 median |depth error| (canonical units: the object's
        # diagonal is 1)
        assert float(both.sum() / (traced.mask | mask).sum()) > 0.7
        assert float((traced.depth[both] - depth[both]).abs().median()) < 0.006
        assert torch.all(traced.depth[~traced.mask] == 0)
