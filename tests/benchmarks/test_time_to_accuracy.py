"""benchmarks/time_to_accuracy.py: the time-to-accuracy rule on hand-made curves, the timer on a
fake method, and the command end to end on the shipped tiny weights at a tiny budget (2
trajectories, 2 learned iterations, 1 classical: ~15 s, most of it Adam on every pixel)."""

import json
import math
import time

import pytest
import torch

from benchmarks import time_to_accuracy as tta
from benchmarks.time_to_accuracy import Method, compare, time_to_reach, timed_run
from benchmarks.time_to_accuracy_report import comparison_table

# ------------------------------------------------------------------------------------ the rule,
# closed form


@pytest.mark.parametrize("level", [9.0, 7.25, 6.0, 5.5, 1.01])
def test_a_linear_curve_reaches_a_level_at_the_first_iteration_at_or_below_it(level):
    """e_t = 10 − t at s_t = 0.5 t: the first iteration with e_t ≤ level is t = ⌈10 − level⌉ (no
    interpolation)."""
    seconds = [0.5 * t for t in range(10)]
    errors = [10.0 - t for t in range(10)]
    assert time_to_reach(seconds, errors, level) == 0.5 * math.ceil(10 - level)


def test_levels_never_reached_at_the_initial_estimate_or_past_nan():
    seconds, errors = [0.0, 1.0, 2.0], [4.0, 3.0, 2.0]
    assert time_to_reach(seconds, errors, 1.99) is None
    # the initial estimate is at the level already
    assert time_to_reach(seconds, errors, 4.0) == 0.0
    assert time_to_reach(seconds, [4.0, math.nan, 1.0], 2.0) == 2.0  # a NaN error reaches nothing
    assert time_to_reach(seconds, [math.nan] * 3, 10.0) is None
    with pytest.raises(ValueError, match="3 times for 2 errors"):
        time_to_reach(seconds, errors[:2], 1.0)


CURVES = {  # learned L: 2 iterations of 1 s; classical C: 3 iterations of 10 s
    "L": {
        "seconds": [0.0, 1.0, 2.0],
        "T": [4.0, 2.0, 1.0],
        "R": [5.0, 4.0, 3.0],
        "S": [9.0, 8.0, 8.5],
    },
    "C": {
        "seconds": [0.0, 10.0, 20.0, 30.0],
        "T": [4.0, 3.0, 2.5, 1.5],
        "R": [5.0, 6.0, 7.0, 8.0],
        "S": [9.0, 8.0, 7.0, 6.0],
    },
}


def test_comparisons_at_both_final_accuracies():
    rows = {(row["metric"], row["level_of"]): row for row in compare("L", "C", CURVES)}
    assert len(rows) == 6
    t_at_c = rows["T", "C"]  # C's final 1.5: L at t = 2 (1.0), C only at its end
    assert (t_at_c["level"], t_at_c["learned_seconds"], t_at_c["classical_seconds"]) == (
        1.5,
        2.0,
        30.0,
    )
    assert t_at_c["ratio"] == 15.0
    t_at_l = rows["T", "L"]  # L's final 1.0: C never gets there
    assert (t_at_l["learned_seconds"], t_at_l["classical_seconds"], t_at_l["ratio"]) == (
        2.0,
        None,
        None,
    )
    # C ends worse (8) than the shared initial estimate (5): both at 0 s, no ratio
    r_at_c = rows["R", "C"]
    assert (r_at_c["learned_seconds"], r_at_c["classical_seconds"], r_at_c["ratio"]) == (
        0.0,
        0.0,
        None,
    )
    s_at_c = rows["S", "C"]  # C's final 6.0: L never gets there
    assert (s_at_c["learned_seconds"], s_at_c["classical_seconds"], s_at_c["ratio"]) == (
        None,
        30.0,
        None,
    )
    s_at_l = rows["S", "L"]  # L's final 8.5 was first reached at its first iteration (8.0), C's too
    assert (s_at_l["learned_seconds"], s_at_l["classical_seconds"], s_at_l["ratio"]) == (
        1.0,
        10.0,
        10.0,
    )
    table = comparison_table(list(rows.values())).splitlines()
    assert len(table) == 2 + 6
    assert "| L | C | T | C's final, 1.5 | 2 s | 30 s | 15× |" in table
    assert "| L | C | T | L's final, 1 | 2 s | not reached | — |" in table
    assert (
        "| L | C | R | C's final, 8 | 0 s (initial estimate) | 0 s (initial estimate) | — (already "
        "at the "
        "initial estimate) |" in table
    )
    assert "| L | C | S | C's final, 6 | not reached | 30 s | — |" in table


# ------------------------------------------------------------------------------------ the timer


def test_the_timer_reads_the_clock_after_every_iteration_and_starts_at_zero():
    cpu = torch.device("cpu")

    def run(views, initial, iterations, on_iteration):
        for t in range(iterations):
            time.sleep(0.03 * (t + 1))
            on_iteration(t, initial)
        time.sleep(0.3)  # after the last iteration: not counted
        return [initial] * (iterations + 1)

    estimates, seconds, cpu_seconds = timed_run(Method(3, run, {}), None, "estimate", 3, cpu)
    assert estimates == ["estimate"] * 4
    assert seconds[0] == cpu_seconds[0] == 0.0
    steps = [b - a for a, b in zip(seconds, seconds[1:], strict=False)]
    # sleeps of 30, 60, 90 ms; a load spike may add to them, never 300 ms
    for t, step in enumerate(steps):
        assert 0.03 * (t + 1) <= step < 0.03 * (t + 1) + 0.1
    # sleeping takes no CPU time
    assert cpu_seconds == sorted(cpu_seconds) and cpu_seconds[-1] < 0.05

    def always_three(views, initial, iterations, on_iteration):
        return run(views, initial, 3, on_iteration)

    with pytest.raises(RuntimeError, match="4 estimates and 3 timed iterations, expected 3 and 2"):
        timed_run(Method(2, always_three, {}), None, "estimate", 2, cpu)


def test_bad_arguments_are_refused():
    for argument in (
        "--iterations=0",
        "--classical-iterations=0",
        "--threads=0",
        "--batch-size=0",
        "--classical=Newton",
    ):
        with pytest.raises(SystemExit):
            tta.parse_arguments([argument])


# ------------------------------------------------------------------------------------ the command


def run_command(out, *extra):
    return tta.main(
        [
            "--trajectories",
            "2",
            "--iterations",
            "2",
            "--classical-iterations",
            "1",
            "--out",
            str(out),
            *extra,
        ]
    )


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    out = tmp_path_factory.mktemp("time_to_accuracy")
    return out, run_command(out)


def check_curves(result):
    curves = result["curves"]
    assert list(curves) == [*tta.LEARNED, *tta.CLASSICAL]
    for name, values in curves.items():
        iterations = 2 if name in tta.LEARNED else 1
        assert result["methods"][name]["iterations"] == iterations
        assert values["seconds"][0] == values["cpu_seconds"][0] == 0.0
        for axis in ("seconds", "cpu_seconds"):
            assert all(b > a for a, b in zip(values[axis], values[axis][1:], strict=False)), (
                name,
                axis,
            )
            assert len(values[axis]) == iterations + 1
        for metric in ("T", "R", "S"):
            assert len(values[metric]) == iterations + 1 and all(
                math.isfinite(v) for v in values[metric]
            )
        assert values["S_missing"] == [0] * (iterations + 1)
        assert len(values["R_median"]) == iterations + 1 and all(
            0 <= v <= 1 for v in values["R_within_15deg"]
        )
        # the shared start
        assert values["R_median"][0] == pytest.approx(curves["TransPoser"]["R_median"][0])
    for metric in ("T", "R", "S"):  # one shared initial estimate: equal errors at t = 0
        initial = {name: values[metric][0] for name, values in curves.items()}
        assert max(initial.values()) - min(initial.values()) <= 1e-9 * max(initial.values()), (
            metric,
            initial,
        )
    # the trained network moves the estimate
    assert curves["TransPoser"]["T"][-1] < curves["TransPoser"]["T"][0]


@pytest.mark.slow  # the command end to end (15-35 s); the default suite keeps its parts' tests
def test_the_command_writes_consistent_curves(measured):
    out, result = measured
    assert json.loads((out / "time_to_accuracy.json").read_text()) == result
    assert result["trajectories"] == 2 and len(set(result["items"])) == 2
    # a subset spreads over the chairs
    assert all(item.endswith("trajectory 0") for item in result["items"])
    check_curves(result)
    assert result["methods"]["Adam"]["settings"]["pixels_per_view"] is None
    assert result["methods"]["Adam, 256 px per view"]["settings"]["pixels_per_view"] == 256
    assert result["methods"]["Levenberg–Marquardt"]["settings"]["method"] == "lm"
    assert result["command"].endswith("--classical-iterations 1 --out " + str(out))


@pytest.mark.slow  # on the end-to-end run of the command
def test_the_comparisons_follow_from_the_curves(measured):
    _, result = measured
    curves, rows = result["curves"], result["comparisons"]
    assert len(rows) == len(tta.LEARNED) * len(tta.CLASSICAL) * 3 * 2
    for row in rows:
        assert row["level"] == curves[row["level_of"]][row["metric"]][-1]
        for side in ("learned", "classical"):
            values = curves[row[side]]
            assert row[f"{side}_seconds"] == time_to_reach(
                values["seconds"], values[row["metric"]], row["level"]
            )
        if row["ratio"] is not None:
            assert row["ratio"] == pytest.approx(row["classical_seconds"] / row["learned_seconds"])


@pytest.mark.slow  # on the end-to-end run of the command
def test_the_plot_and_the_tables(measured):
    from PIL import Image

    out, result = measured
    with Image.open(out / "time_to_accuracy.png") as image:
        assert image.format == "PNG" and image.width > 1000
    markdown = (out / "time_to_accuracy.md").read_text()
    assert result["command"] in markdown and "(time_to_accuracy.png)" in markdown
    for name, values in result["curves"].items():
        final = values["T"][-1]
        total = values["seconds"][-1]
        assert f"| {name} | {len(values['seconds']) - 1} | {total:.3g} |" in markdown
        assert f" | {values['cpu_seconds'][-1] / total:.2f} | " in markdown
        assert f"→ **{final:.3g}** |" in markdown
        assert (
            f"| {name} | 0 | 0 | {values['T'][0]:.3g} | {values['R'][0]:.3g} | "
            f"{values['S'][0]:.3g} |" in markdown
        )
    assert markdown.count("\n| TransPoser | Adam | ") == 6


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_the_command_on_cuda(tmp_path):
    result = run_command(tmp_path, "--device", "cuda")
    assert result["device"] == "cuda" and "GPU" in result["machine"]
    check_curves(result)
