"""The main job from shipped weights (``cli.demo``): weights checked first, then every stage, then
one report whose links resolve, whose table holds each method's own test errors and whose figures
have a row per iteration. The weights are tiny one-batch fits on small data (the demo tests them on
the data they were trained on)."""

import contextlib
import io
import json
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import cli
from app.demo_report import comparison_table, write_convergence_comparison, write_demo_report
from app.folder_prediction import overlay_size
from app.shipped_weights import WeightsError, export_weights, write_checksums

SMALL_DEEPDDF = [
    "--config",
    "configs/deepddf_tiny.yaml",
    "--data.init_args.num_procedural=24",
    "--data.init_args.image_size=24",
    "--data.init_args.test_image_size=24",
    "--data.init_args.views_per_instance=6",
    "--data.init_args.val_views_per_instance=1",
    "--data.init_args.batch_size=4",
    "--model.init_args.rays_per_view=64",
    "--model.init_args.normal_rays_per_view=16",
    "--model.init_args.inference_steps=2",
    "--model.init_args.fusion_views_size=16",
    "--model.init_args.chamfer_points=300",
    "--model.init_args.export_ply=2",
]
SMALL_TRANSPOSER = [
    "--config",
    "configs/transposer_tiny.yaml",
    "--model.init_args.iterations=3",
    "--model.init_args.warmup_iterations=3",
    "--model.init_args.crop_size=32",
    "--model.init_args.fusion_views_size=16",
    "--model.init_args.chamfer_points=300",
    "--data.init_args.num_procedural=24",
    "--data.init_args.image_size=32",
    "--data.init_args.batch_size=2",
    "--data.init_args.test_trajectories_per_instance=2",
]
ONE_BATCH = [
    "--trainer.logger=false",
    "--trainer.enable_progress_bar=false",
    "--trainer.enable_model_summary=false",
    "--trainer.limit_train_batches=1",
    "--trainer.limit_val_batches=0",
    "--trainer.max_epochs=1",
]
LINK = re.compile(r"\]\(([^)\s]+)\)|<img src=\"([^\"]+)\"")


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """A shipped-weights folder: the three models fit for one batch, exported, with SHA256SUMS."""
    runs, folder = tmp_path_factory.mktemp("fits"), tmp_path_factory.mktemp("weights")
    cli.main(["fit", *SMALL_DEEPDDF, *ONE_BATCH, f"--trainer.default_root_dir={runs / 'deepddf'}"])
    deepddf = export_weights(
        runs / "deepddf" / "checkpoints" / "last.ckpt", folder / "deepddf_tiny.ckpt"
    )
    for name, extra in (
        ("transposer_tiny", []),
        ("baseline_ma_tiny", ["--config", cli.DEMO_CONFIGS["baseline"][1]]),
    ):
        cli.main(
            [
                "fit",
                *SMALL_TRANSPOSER,
                *map(str, extra),
                *ONE_BATCH,
                f"--trainer.default_root_dir={runs / name}",
                f"--model.init_args.deepddf_checkpoint={deepddf}",
            ]
        )
        export_weights(runs / name / "checkpoints" / "last.ckpt", folder / f"{name}.ckpt")
    write_checksums(folder)
    return folder


@pytest.fixture(scope="module")
def demo(weights, tmp_path_factory):
    """``(out, report, printed)`` of one demo from ``weights``."""
    out, printed = tmp_path_factory.mktemp("demo"), io.StringIO()
    with contextlib.redirect_stdout(printed):
        report = cli.demo(out=out, weights=weights, instances=1, size=32)
    return out, report, printed.getvalue()


def test_the_demo_tests_the_shipped_models_and_reports_every_stage(demo):
    out, report, printed = demo
    assert report == out / "report.md"
    text = report.read_text()
    for stage in (
        "contact sheet",
        "test deepddf",
        "validate deepddf",
        "test transposer",
        "test baseline",
        "test trajectories iteration by iteration",
    ):
        assert re.search(rf"\| [^|]*{stage}[^|]* \| \d+ s \|", text), stage
        assert re.search(rf"=== demo: [^\n]*{stage}[^\n]* \(expected: [^)]+\) ===", printed), stage
    assert json.loads((out / "deepddf_tiny" / "summary" / "test_chamfer.json").read_text())[
        "per_instance"
    ]
    for run in ("transposer_tiny", "baseline_ma_tiny"):
        assert (
            len(
                json.loads((out / run / "summary" / "test_errors.json").read_text())[
                    "per_iteration"
                ]["T"]
            )
            == 4
        )
    modes = [
        json.loads((out / run / "summary" / "test_errors.json").read_text())["mode"]
        for run in ("transposer_tiny", "baseline_ma_tiny")
    ]
    assert modes == ["transposer", "baseline_ma"]  # each run tested its own checkpoint
    assert "sha256 `" in text and "deepddf_tiny.ckpt" in text


def test_every_link_of_the_report_resolves_inside_the_demo_folder(demo):
    out, report, _ = demo
    links = [markdown or html for markdown, html in LINK.findall(report.read_text())]
    assert {
        "contact_sheet.png",
        "convergence.png",
        "deepddf_tiny/summary/latent_pca.png",
        "deepddf_tiny/summary/val_views_0.png",
        "figures/trajectory_0.png",
        "figures/trajectory_2.png",
    } <= set(links)
    assert any(link.endswith(".ply") for link in links)
    for link in links:
        assert (out / link).is_file() and (out / link).resolve().is_relative_to(out.resolve()), link


def table_rows(text: str) -> dict[int, list[float]]:
    """The report's per-iteration table: ``{iteration: [cells…]}``."""
    rows = {}
    for line in text.splitlines():
        cells = [cell.strip() for cell in line.strip("|").split("|")]
        if line.startswith("| ") and cells[0].isdigit() and len(cells) == 7:
            rows[int(cells[0])] = [float(cell) for cell in cells[1:]]
    return rows


def test_the_table_holds_both_methods_test_errors(demo):
    out, report, printed = demo
    rows = table_rows(report.read_text())
    reports = [
        json.loads((out / run / "summary" / "test_errors.json").read_text())["per_iteration"]
        for run in ("transposer_tiny", "baseline_ma_tiny")
    ]
    assert sorted(rows) == list(range(4))
    for t, cells in rows.items():
        assert cells == [round(r[m][t], 3) for m in ("T", "R", "S") for r in reports]
    assert comparison_table(dict(zip(cli.DEMO_METHODS.values(), reports, strict=True))) in printed


def test_each_trajectory_figure_has_a_row_per_iteration(demo):
    out, _, _ = demo
    # the initial estimate and one per iteration
    rows = len(
        json.loads((out / "transposer_tiny" / "summary" / "test_errors.json").read_text())[
            "per_iteration"
        ]["T"]
    )
    height, width = overlay_size(32, 32)
    for index in range(cli.DEMO_TRAJECTORIES):
        image = Image.open(out / "figures" / f"trajectory_{index}.png")
        assert image.size == (width, rows * height)
        assert len(np.unique(np.asarray(image.convert("L")))) > 20  # drawn, not blank


def test_the_online_estimates_are_printed_and_reported_per_frame(demo):
    out, report, printed = demo
    frames = re.findall(
        r"^frame (\d): translation \(.*\) m \(error [\d.]+ m\), scale \(.*\), rotation error "
        r"[\d.]+°, silhouette mismatch \[([\d., ]+)\]$",
        printed,
        re.MULTILINE,
    )
    assert [int(k) for k, _ in frames] == [0, 1, 2]
    assert [len(m.split(",")) for _, m in frames] == [1, 2, 3]  # one mismatch per frame seen so far
    assert re.search(r"^true pose: translation \(.*\) m, scale \(.*\)$", printed, re.MULTILINE)
    assert (
        "\n".join(line for line in printed.splitlines() if line.startswith("frame "))
        in report.read_text()
    )


def test_a_second_demo_into_the_same_folder_is_refused_before_it_runs(demo, weights):
    out, report, _ = demo
    before = report.read_bytes()
    with pytest.raises(
        cli.RunFolderInUse, match=r"deepddf_tiny already holds a run: pass --overwrite true"
    ):
        cli.demo(out=out, weights=weights, instances=1, size=32)
    assert report.read_bytes() == before


def test_an_overwriting_demo_killed_midway_leaves_no_report_pointing_at_deleted_results(
    tmp_path, monkeypatch
):
    """``--overwrite true`` deleted every run's summary first and left the old report.md linking to
    them when killed. The Lightning stages are replaced by a SIGTERM (cli.exit_on_sigterm) during
    the first one."""
    out, runs = tmp_path / "demo", ("deepddf_tiny", "transposer_tiny", "baseline_ma_tiny")
    for run in runs:
        (out / run / "summary").mkdir(parents=True)
        (out / run / "summary" / "test_errors.json").write_text("{}")
        (out / run / "config.yaml").write_text("")
    (out / "figures").mkdir()
    (out / "figures" / "trajectory_0.png").write_bytes(b"")
    (out / "convergence.png").write_bytes(b"")
    (out / "report.md").write_text(
        "".join(f"[{run}]({run}/summary/test_errors.json)\n" for run in runs)
        + "![convergence](convergence.png)\n![trajectory 0](figures/trajectory_0.png)\n"
    )
    monkeypatch.setattr(
        cli, "shipped_weights", lambda folder, names: {m: folder / n for m, n in names.items()}
    )
    monkeypatch.setattr(cli, "shipped_provenance", lambda folder, checkpoints: [])
    monkeypatch.setattr(cli, "write_contact_sheet", lambda *args: None)
    monkeypatch.setattr(cli, "data_overrides", lambda checkpoint: [])
    monkeypatch.setattr(cli, "main", lambda argv: sys.exit(143))
    with pytest.raises(SystemExit):
        cli.demo(out=out, weights=tmp_path, overwrite=True)
    assert not (out / "deepddf_tiny" / "summary").exists()  # the run being tested was cleared
    for report in out.rglob("report.md"):
        for markdown, html in LINK.findall(report.read_text()):
            assert (report.parent / (markdown or html)).is_file(), markdown or html
    # the old run's figures
    assert not (out / "convergence.png").exists() and not (out / "figures").exists()
    assert (
        out / "transposer_tiny" / "summary" / "test_errors.json"
    ).is_file()  # not reached: kept until its test


def test_missing_or_changed_weights_stop_the_demo_before_anything_runs(weights, tmp_path):
    with pytest.raises(
        WeightsError,
        match=rf"{tmp_path / 'none'}.*SHA256SUMS: no such file(.|\n)*make reproduce"
        r"(.|\n)*--train true",
    ):
        cli.demo(out=tmp_path / "out", weights=tmp_path / "none")
    changed = tmp_path / "changed"
    shutil.copytree(weights, changed)
    (changed / "transposer_tiny.ckpt").write_bytes(b"a Git LFS pointer")
    with pytest.raises(
        WeightsError, match=rf"{changed / 'transposer_tiny.ckpt'}: sha256 [0-9a-f]{{64}} differs"
    ):
        cli.demo(out=tmp_path / "out", weights=changed)
    shutil.copy(weights / "transposer_tiny.ckpt", changed)
    # one unlisted
    (changed / "SHA256SUMS").write_text((changed / "SHA256SUMS").read_text().split("\n", 1)[1])
    with pytest.raises(WeightsError, match=r"does not list baseline_ma_tiny\.ckpt"):
        cli.demo(out=tmp_path / "out", weights=changed)
    assert not (tmp_path / "out").exists()


def fake_run(folder: Path, mode: str, offset: float) -> Path:
    summary = folder / "summary"
    summary.mkdir(parents=True)
    curves = {
        m: [offset + scale * t for t in range(5)]
        for m, scale in (("T", 1.0), ("R", -0.5), ("S", 0.25))
    }
    (summary / "test_errors.json").write_text(
        json.dumps({"category": "chair", "mode": mode, "per_iteration": curves})
    )
    return folder


def test_the_report_alone_from_run_files(tmp_path):
    """Distinct numbers per method: a column of the wrong method or iteration fails."""
    deepddf = tmp_path / "deepddf_tiny" / "summary"
    (deepddf / "reconstructions").mkdir(parents=True)
    (deepddf / "test_chamfer.json").write_text(
        json.dumps({"mean": 0.0042, "per_instance": {"a": 0.004, "b": 0.0044}})
    )
    (deepddf / "reconstructions" / "test_0000.ply").write_text("ply\n")
    (tmp_path / "contact_sheet.png").write_bytes(b"")
    (tmp_path / "instances.json").write_text("[]")
    methods = {
        "TransPoser": fake_run(tmp_path / "tp", "transposer", 10.0),
        "Baseline": fake_run(tmp_path / "ma", "baseline_ma", 20.0),
    }
    report = write_demo_report(
        tmp_path,
        deepddf.parent,
        methods,
        ["frame 0: …"],
        [],
        ["from somewhere"],
        [("contact sheet", 1.4)],
    )
    text = report.read_text()
    rows = table_rows(text)
    assert rows[0] == [10.0, 20.0, 10.0, 20.0, 10.0, 20.0] and rows[4] == [
        14.0,
        24.0,
        8.0,
        18.0,
        11.0,
        21.0,
    ]
    assert "4.20 ×10⁻³" in text and "over 2 test chairs" in text and "(No latent PCA plot" in text
    assert "| contact sheet | 1 s |" in text and "from somewhere" in text and "frame 0: …" in text
    for markdown, html in LINK.findall(text):
        assert (tmp_path / (markdown or html)).is_file(), markdown or html
    (tmp_path / "ma" / "summary" / "test_errors.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"ma/summary/test_errors\.json: no test report"):
        write_demo_report(tmp_path, deepddf.parent, methods, [], [], [], [])


def test_the_confidence_table_gives_each_methods_auroc_and_threshold():
    from app.demo_report import confidence_table

    calibration = {
        "success": "R_within_15deg and t_within_5cm",
        "auroc": 0.912,
        "success_rate": 0.4,
        "threshold": {"score": 0.1234, "precision": 0.92, "recall": 0.5, "accepted": 0.25},
        "reliability": [],
    }
    table = confidence_table(
        {
            "TransPoser": {"score_calibration": calibration, "score_auroc_coarse": 0.876},
            "Baseline": {"score_calibration": {**calibration, "threshold": None}},
            "Old": {},
        }
    )
    lines = table.splitlines()
    assert "R_within_15deg and t_within_5cm" in lines[0] and len(lines) == 4
    assert (
        lines[2]
        == "| TransPoser | 0.91 | 0.88 | 40% | score ≤ 0.123: 92% succeed, 25% of estimates kept |"
    )
    assert lines[3] == "| Baseline | 0.91 | — | 40% | — |"
    assert confidence_table({"Old": {}}) == ""


def test_the_report_leads_with_each_methods_success_rates(tmp_path):
    """The distributions of test_errors.json, last iteration, per method (an older report without
    them: no row)."""
    from app.demo_report import success_table

    def report(median_r, within_15):
        rates = {
            "R_within_5deg": [0.0, 0.1],
            "R_within_15deg": [0.0, within_15],
            "R_within_30deg": [0.0, 0.9],
            "t_within_2cm": [0.0, 0.25],
            "t_within_5cm": [0.1, 0.5],
        }
        return {"median_per_iteration": {"R": [20.0, median_r]}, "success_per_iteration": rates}

    table = success_table(
        {"TransPoser": report(1.0, 0.75), "Baseline": report(2.0, 0.5), "Old": {}}
    )
    lines = table.splitlines()
    assert lines[2] == "| TransPoser | 5.7° | 10% | 75% | 90% | 25% | 50% |"  # 0.1 rad = 5.73°
    assert lines[3] == "| Baseline | 11.5° | 10% | 50% | 90% | 25% | 50% |" and len(lines) == 4
    assert success_table({"Old": {}}) == ""
    deepddf = tmp_path / "deepddf_tiny" / "summary"
    deepddf.mkdir(parents=True)
    (deepddf / "test_chamfer.json").write_text(
        json.dumps({"mean": 0.004, "per_instance": {"a": 0.004}})
    )
    run = fake_run(tmp_path / "tp", "transposer", 10.0)
    errors = json.loads((run / "summary" / "test_errors.json").read_text())
    (run / "summary" / "test_errors.json").write_text(json.dumps({**errors, **report(1.0, 0.75)}))
    text = write_demo_report(
        tmp_path, deepddf.parent, {"TransPoser": run}, [], [], [], []
    ).read_text()
    assert text.index("## How often the estimate is right") < text.index("## The data")
    assert "| TransPoser | 5.7° | 10% | 75% | 90% | 25% | 50% |" in text


def test_the_convergence_plot_draws_each_method_on_three_labelled_panels(tmp_path, monkeypatch):
    import matplotlib.figure

    saved = []
    monkeypatch.setattr(
        matplotlib.figure.Figure,
        "savefig",
        lambda figure, *a, **k: saved.append(figure) or Path(a[0]).write_bytes(b"png"),
    )
    curves = {
        "A": {"T": [3.0, 2.0], "R": [2.0, 1.0], "S": [5.0, 5.0]},
        "B": {"T": [3.0, 2.5], "R": [2.0, 1.5], "S": [5.0, 4.0]},
    }
    write_convergence_comparison(tmp_path / "c.png", curves, "title")
    axes = saved[0].axes
    assert [axis.get_ylabel() for axis in axes] == [
        "translation MSE (×10⁻² m²)",
        "rotation, Riemannian (×10⁻¹ rad)",
        "shape, Chamfer (×10⁻³)",
    ]
    assert all(axis.get_xlabel().startswith("iteration") for axis in axes)
    for axis, metric in zip(axes, ("T", "R", "S"), strict=True):
        assert [list(line.get_ydata()) for line in axis.get_lines()] == [
            curves["A"][metric],
            curves["B"][metric],
        ]
    assert [text.get_text() for text in axes[0].get_legend().get_texts()] == ["A", "B"]


def test_the_report_says_where_the_tests_started():
    from app.demo_report import start_description

    assert start_description(None) == "a random rotation"
    assert (
        start_description(
            {"init_rotation": "haar", "init_rotation_max_deg": 180.0, "multi_start": {"starts": 1}}
        )
        == "a uniformly random rotation"
    )
    bounded = {
        "init_rotation": "axis_angle",
        "init_rotation_max_deg": 90.0,
        "multi_start": {"starts": 8},
    }
    assert start_description(bounded) == (
        "the true rotation turned by up to 90° about a random axis, 8 starts per trajectory, the "
        "best-scored kept"
    )
