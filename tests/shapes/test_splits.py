import pytest

from shapes.splits import select_split, split_of


def test_splits_are_deterministic_disjoint_and_proportional():
    keys = [f"procedural/chair/{i:05d}/seed0" for i in range(20000)]
    parts = {split: select_split(keys, split) for split in ("train", "val", "test")}
    assert sum(len(p) for p in parts.values()) == len(keys)
    assert set(parts["train"]).isdisjoint(parts["val"]) and set(parts["val"]).isdisjoint(
        parts["test"]
    )
    assert len(parts["train"]) / len(keys) == pytest.approx(0.8, abs=0.01)
    assert len(parts["test"]) / len(keys) == pytest.approx(0.1, abs=0.01)
    # a key's split does not depend on the other keys, nor on their order
    val = set(parts["val"])
    assert select_split(list(reversed(keys[:500])), "val") == [
        k for k in reversed(keys[:500]) if k in val
    ]
    assert split_of("shapenet/03001627/abc", (0.5, 0.25, 0.25)) == split_of(
        "shapenet/03001627/abc", (0.5, 0.25, 0.25)
    )


def test_fractions_move_boundaries_monotonically():
    keys = [f"k{i}" for i in range(3000)]
    small = set(select_split(keys, "train", (0.5, 0.25, 0.25)))
    large = set(select_split(keys, "train", (0.7, 0.15, 0.15)))
    assert small < large


def test_bad_arguments():
    with pytest.raises(ValueError, match="sum"):
        split_of("a", (0.5, 0.5, 0.5))
    with pytest.raises(ValueError, match="unknown split"):
        select_split(["a"], "validation")
