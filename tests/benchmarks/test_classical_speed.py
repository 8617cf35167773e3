"""benchmarks/classical_speed.py at toy sizes: every method timed on the same scene, ratios against
TransPoser."""

import pytest
import torch

from benchmarks.classical_speed import METHODS, main


def test_every_method_is_timed_and_compared_with_transposer(tmp_path):
    result = main(
        [
            "--size",
            "16",
            "--views",
            "2",
            "--iterations",
            "2",
            "--batch",
            "1",
            "--crop-size",
            "16",
            "--repeats",
            "1",
            "--json",
            str(tmp_path / "speed.json"),
        ]
    )
    seconds = result["seconds_per_iteration_per_trajectory"]
    assert set(seconds) == {"TransPoser", *METHODS} and all(value > 0 for value in seconds.values())
    assert result["ratio_to_transposer"]["TransPoser"] == pytest.approx(1.0)
    for name, ratio in result["ratio_to_transposer"].items():
        assert ratio == pytest.approx(seconds[name] / seconds["TransPoser"])
    assert (tmp_path / "speed.json").is_file()


@pytest.mark.gpu
def test_the_cuda_path_times_every_method(tmp_path):
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    result = main(
        [
            "--size",
            "16",
            "--views",
            "2",
            "--iterations",
            "2",
            "--batch",
            "1",
            "--crop-size",
            "16",
            "--repeats",
            "1",
            "--device",
            "cuda",
        ]
    )
    assert all(value > 0 for value in result["seconds_per_iteration_per_trajectory"].values())
