"""The stages of the main job (``python cli.py demo``) that need no command line: timing a stage,
removing an earlier report, the contact sheet, the shipped weights' check and provenance, a
checkpoint's stored data settings, and the trajectory figures with the online estimator's run.
``cli.py`` runs the Lightning stages between them."""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def stage(name: str, expected: str, stages: list[tuple[str, float]]) -> Iterator[None]:
    """One demo stage: a line with its expected time before, its measured time after (appended to
    ``stages`` as ``(name, seconds)``)."""
    print(f"\n=== demo: {name} (expected: {expected}) ===", flush=True)
    start = time.perf_counter()
    yield
    stages.append((name, time.perf_counter() - start))
    print(f"=== demo: {name}: {stages[-1][1]:.0f} s ===", flush=True)


REPORT_OUTPUTS = ("report.md", "convergence.png", "figures")
"""What a demo writes from its runs' results, after them: an earlier demo's copies go before any run
changes."""


def remove_earlier_report(out: Path) -> list[Path]:
    """Delete an earlier demo's :data:`REPORT_OUTPUTS` in ``out`` (before its runs' results are
    replaced, so a demo killed midway leaves no report linking to deleted or newer files; the new
    one is written last). Returns what went."""
    import shutil

    removed = [out / name for name in REPORT_OUTPUTS if (out / name).exists()]
    for path in removed:
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    if removed:
        print(f"removed the earlier report of {out}: {', '.join(path.name for path in removed)}")
    return removed


def write_contact_sheet(out: Path, instances: int, size: int, seed: int) -> Path:
    """``out/contact_sheet.png`` (rendered depth and normals of ``instances`` of each category,
    ``size`` pixels) and ``out/instances.json`` (each instance's key, synset id, symmetry label,
    generator parameters)."""
    from shapes.contact_sheet import render_showcase, write_contact_sheet
    from shapes.furniture import CATEGORIES, generate

    out.mkdir(parents=True, exist_ok=True)
    rows, records = [], []
    for category in CATEGORIES:
        items = [generate(category, index, seed) for index in range(instances)]
        rows.append((category, [render_showcase(item.mesh(), size) for item in items]))
        records += [
            {
                "key": i.key,
                "synset_id": i.synset_id,
                "symmetry": i.symmetry,
                "params": dict(i.params),
            }
            for i in items
        ]
    sheet = write_contact_sheet(rows, out / "contact_sheet.png")
    (out / "instances.json").write_text(json.dumps(records, indent=1))
    print(f"wrote {sheet} and {out / 'instances.json'} ({len(records)} instances)")
    return sheet


def shipped_weights(folder: Path, names: dict[str, str]) -> dict[str, Path]:
    """The demo's checkpoints ``{model: file name}`` in ``folder``, each checked against
    ``folder/SHA256SUMS``; a missing or changed one stops the demo (:class:`WeightsError`) before
    anything runs, naming the file and how to make them."""
    from app.shipped_weights import CHECKSUMS, WeightsError, verify_weights

    how = (
        "`make reproduce` trains the three tiny models and exports them into weights/tiny/ (a few "
        "hours on 2 CPU cores), or `python cli.py demo --train true` trains them for this demo "
        f"without {folder}"
    )
    try:
        listed = verify_weights(folder)
    except WeightsError as error:
        raise WeightsError(
            f"the demo's shipped weights in {folder} cannot be used: {error}.\n{how}"
        ) from None
    unlisted = [name for name in names.values() if name not in listed]
    if unlisted:
        raise WeightsError(
            f"{folder / CHECKSUMS} does not list {', '.join(unlisted)}: the demo needs "
            f"{', '.join(names.values())}.\n{how}"
        )
    print(f"{folder}: {', '.join(listed)} match {folder / CHECKSUMS}")
    return {model: folder / name for model, name in names.items()}


def shipped_provenance(folder: Path, checkpoints: dict[str, Path]) -> list[str]:
    """Report lines: each shipped checkpoint, its sha256 and how long it trained."""
    import torch

    from app.shipped_weights import CHECKSUMS, read_checksums

    listed = read_checksums(folder)
    lines = [
        f"Shipped weights from `{folder}` (each file's sha256 checked against "
        f"`{folder / CHECKSUMS}`; `make reproduce` trains them again):",
        "",
    ]
    for path in checkpoints.values():
        entries = torch.load(path, map_location="cpu", weights_only=True)
        epochs = entries.get("epoch", -1) + 1
        trained = (
            f"{epochs} epoch{'s' * (epochs != 1)}, {entries.get('global_step')} optimiser steps"
            if epochs
            else "for an unrecorded time"
        )
        lines.append(f"- `{path.name}`: sha256 `{listed[path.name]}`, trained {trained}")
    return lines


def stored_data_settings(checkpoint: Path) -> dict:
    """The datamodule's init arguments stored in ``checkpoint`` (those of its training run; none in
    a checkpoint written without a datamodule)."""
    import torch

    stored = torch.load(checkpoint, map_location="cpu", weights_only=True).get(
        "datamodule_hyper_parameters"
    )
    # not _class_path, _instantiator
    return {k: v for k, v in (stored or {}).items() if not k.startswith("_")}


def checkpoint_data_settings(config: Path, checkpoint: Path) -> dict:
    """The datamodule's init arguments of ``config`` with those stored in ``checkpoint`` on top: the
    data a shipped model was trained and tested with, whatever the config says now."""
    import yaml

    return {
        **yaml.safe_load(Path(config).read_text())["data"]["init_args"],
        **stored_data_settings(checkpoint),
    }


def data_overrides(checkpoint: Path) -> list[str]:
    """``--data.init_args.<name>=<value>`` for :func:`stored_data_settings`, so a shipped model is
    tested on its own data whatever the config says now."""
    return [
        f"--data.init_args.{k}={v if isinstance(v, str) else json.dumps(v)}"
        for k, v in stored_data_settings(checkpoint).items()
    ]


def trajectory_figures(
    checkpoint: Path, folder: Path, config: Path, count: int
) -> tuple[list[Path], list[str]]:
    """``count`` test trajectories (of different chairs, on the checkpoint's own data) through
    the TransPoser ``checkpoint`` iteration by iteration, as ``folder/trajectory_<i>.png``, and the
    online estimator on the first of them (its printed lines)."""
    from app.demo_report import online_estimates, write_trajectory_figure
    from datamodules.trajectories import TrajectoryDataModule
    from lightning_modules.transposer_module import TransPoserModule

    settings = checkpoint_data_settings(config, checkpoint)
    data = TrajectoryDataModule(**settings)
    data.setup("test")
    module = TransPoserModule.load_from_checkpoint(checkpoint, map_location="cpu").eval()
    items, per_instance = len(data.test_set), settings["test_trajectories_per_instance"]
    picked = list(range(0, items, per_instance))[:count]  # item i: instance i // per_instance
    picked += [i for i in range(items) if i not in picked][: count - len(picked)]
    figures = []
    for index, item in enumerate(data.test_set[i] for i in picked):
        figures.append(write_trajectory_figure(module, item, folder / f"trajectory_{index}.png"))
        print(f"wrote {figures[-1]} ({item['key']}, trajectory {int(item['trajectory'])})")
    return figures, online_estimates(module, data.test_set[picked[0]])
