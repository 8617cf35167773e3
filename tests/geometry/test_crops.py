"""``mask_box`` against a naive loop and ``crop_to_boxes`` against naive bilinear sampling (pixel
centres at integer coordinates, the box corners on the output's corner pixel centres, zero outside
the image)."""

import numpy as np
import pytest
import torch

from geometry.crops import crop_support, crop_to_boxes, mask_box


def naive_box(mask):
    """(u_min − 0.5, v_min − 0.5, u_max + 0.5, v_max + 0.5) of the set pixels, by a loop."""
    u_min = v_min = np.inf
    u_max = v_max = -np.inf
    for v in range(mask.shape[0]):
        for u in range(mask.shape[1]):
            if mask[v, u]:
                u_min, u_max, v_min, v_max = (
                    min(u_min, u),
                    max(u_max, u),
                    min(v_min, v),
                    max(v_max, v),
                )
    return [u_min - 0.5, v_min - 0.5, u_max + 0.5, v_max + 0.5]


def naive_bilinear(image, u, v):
    """(C,) value of a (C, H, W) image at the continuous pixel (u, v); out-of-image neighbours count
    as 0."""
    height, width = image.shape[-2:]
    u0, v0 = int(np.floor(u)), int(np.floor(v))
    value = np.zeros(image.shape[0])
    for uu, wu in ((u0, 1 - (u - u0)), (u0 + 1, u - u0)):
        for vv, wv in ((v0, 1 - (v - v0)), (v0 + 1, v - v0)):
            if 0 <= uu < width and 0 <= vv < height:
                value += wu * wv * image[:, vv, uu]
    return value


def test_mask_box_matches_a_naive_loop():
    generator = np.random.default_rng(0)
    masks = np.zeros((2, 3, 9, 14), dtype=bool)
    for index in np.ndindex(2, 3):
        v0, u0 = generator.integers(0, 9), generator.integers(0, 14)
        v1, u1 = generator.integers(v0, 9), generator.integers(u0, 14)
        block = generator.random((v1 - v0 + 1, u1 - u0 + 1)) < 0.3
        block[generator.integers(0, v1 - v0 + 1), generator.integers(0, u1 - u0 + 1)] = True
        masks[index][v0 : v1 + 1, u0 : u1 + 1] = block
    masks[1, 2] = False
    masks[1, 2, 8, 13] = masks[1, 2, 0, 0] = True  # the full image
    masks[0, 0] = False
    masks[0, 0, 4, 6] = True  # a single pixel
    boxes = mask_box(torch.from_numpy(masks))
    assert boxes.shape == (2, 3, 4)
    for index in np.ndindex(2, 3):
        assert boxes[index].tolist() == naive_box(masks[index]), index
    assert boxes[1, 2].tolist() == [-0.5, -0.5, 13.5, 8.5]
    assert boxes[0, 0].tolist() == [5.5, 3.5, 6.5, 4.5]


def test_mask_box_of_a_non_square_off_centre_mask():
    mask = torch.zeros(10, 16, dtype=torch.bool)
    mask[2, 11] = mask[6, 13] = mask[4, 9] = mask[3, 14] = True  # rows 2..6, columns 9..14
    assert mask_box(mask).tolist() == [8.5, 1.5, 14.5, 6.5]
    assert mask_box(mask.T).tolist() == [1.5, 8.5, 6.5, 14.5]  # transposing swaps u and v


def test_an_empty_mask_is_refused():
    masks = torch.ones(3, 4, 5, dtype=torch.bool)
    masks[1] = False
    with pytest.raises(ValueError, match="empty mask"):
        mask_box(masks)


def test_crop_of_a_linear_image_puts_the_box_corners_on_the_corner_pixels():
    """Bilinear sampling reproduces an affine image exactly: output (i, j) holds I(u0 + j Δu, v0 + i
    Δv)."""
    height, width, size = 13, 21, 5
    v, u = np.mgrid[0:height, 0:width].astype(float)
    image = torch.from_numpy(np.stack([u + 100 * v, 2 * u - v])[None])  # (1, 2, H, W)
    box = (3.0, 2.0, 17.0, 6.0)  # 14 wide, 4 tall, off-centre
    crop = crop_to_boxes(image, torch.tensor([box], dtype=torch.float64), size)
    assert crop.shape == (1, 2, size, size)
    uu = box[0] + np.arange(size) * (box[2] - box[0]) / (size - 1)
    vv = box[1] + np.arange(size) * (box[3] - box[1]) / (size - 1)
    expected = np.stack([uu[None, :] + 100 * vv[:, None], 2 * uu[None, :] - vv[:, None]])
    torch.testing.assert_close(crop[0], torch.from_numpy(expected))


def test_crop_matches_naive_bilinear_sampling():
    generator = torch.Generator().manual_seed(0)
    images = torch.rand(3, 2, 11, 17, generator=generator, dtype=torch.float64)
    boxes = torch.tensor(
        [
            [2.3, 1.6, 14.1, 6.2],  # fractional, wider than tall
            [5.5, 0.5, 8.5, 9.5],  # taller than wide
            [-0.5, -0.5, 16.5, 10.5],
        ],  # the whole image: half-weighted borders
        dtype=torch.float64,
    )
    size = 6
    crops = crop_to_boxes(images, boxes, size)
    assert crops.shape == (3, 2, size, size)
    for n in range(3):
        u0, v0, u1, v1 = boxes[n].tolist()
        for i in range(size):
            for j in range(size):
                expected = naive_bilinear(
                    images[n].numpy(),
                    u0 + j * (u1 - u0) / (size - 1),
                    v0 + i * (v1 - v0) / (size - 1),
                )
                torch.testing.assert_close(
                    crops[n, :, i, j], torch.from_numpy(expected), rtol=0, atol=1e-10
                )


def test_crop_of_the_mask_box_covers_the_mask():
    """A crop of a mask to its own box sees the object in every row and column and no pixel beyond
    it."""
    mask = torch.zeros(1, 1, 12, 20, dtype=torch.float64)
    mask[0, 0, 3:6, 4:15] = 1.0  # 3 rows x 11 columns
    box = mask_box(mask[:, 0] > 0).double()
    crop = crop_to_boxes(mask, box, 7)[0, 0]  # v steps of 0.5 pixel
    # on mask pixels
    torch.testing.assert_close(crop[1:-1, 1:-1], torch.ones(5, 5, dtype=torch.float64))
    # pixel edges
    torch.testing.assert_close(crop[0, 1:-1], torch.full((5,), 0.5, dtype=torch.float64))
    torch.testing.assert_close(crop[1:-1, 0], torch.full((5,), 0.5, dtype=torch.float64))
    assert float(crop[0, 0]) == pytest.approx(0.25)


def test_mask_box_by_hand():
    mask = torch.zeros(2, 6, 8, dtype=torch.bool)
    mask[0, 2:5, 3:7] = True  # rows 2..4, columns 3..6
    mask[1] = True
    torch.testing.assert_close(
        mask_box(mask), torch.tensor([[2.5, 1.5, 6.5, 4.5], [-0.5, -0.5, 7.5, 5.5]])
    )
    with pytest.raises(ValueError, match="empty mask"):
        mask_box(torch.zeros(1, 4, 4, dtype=torch.bool))


def test_an_image_zero_outside_the_crop_support_crops_like_the_full_image():
    """The support holds every pixel the bilinear crop reads: outside it the image can be anything.
    A support one pixel narrower on any side changes the crop (so the margin is needed, not only
    sufficient)."""
    generator = torch.Generator().manual_seed(1)
    masks = torch.zeros(4, 13, 19, dtype=torch.bool)
    masks[0, 2:7, 3:15] = True
    masks[1, 0:13, 0:4] = True  # touches the image border
    masks[2, 5, 9] = True  # a single pixel
    masks[3, 4:12, 10:17] = True
    boxes = mask_box(masks).double()
    images = torch.rand(4, 3, 13, 19, generator=generator, dtype=torch.float64) + 0.5
    support = crop_support(boxes, 13, 19)
    assert support.shape == (4, 13, 19) and (support | ~masks).all()
    full = crop_to_boxes(images, boxes, 8)
    torch.testing.assert_close(
        crop_to_boxes(images * support[:, None], boxes, 8), full, rtol=0, atol=0
    )
    for side in range(4):
        narrower = boxes.clone()
        narrower[:, side] += 1.0 if side < 2 else -1.0
        cut = images * crop_support(narrower, 13, 19)[:, None]
        changed = (crop_to_boxes(cut, boxes, 8) != full).flatten(1).any(1)
        assert changed[[0, 3]].all(), side  # the boxes with room around them on every side
