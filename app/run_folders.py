"""Run folders: one run per folder, and the data source checked before anything is built.

A run folder (``trainer.default_root_dir``) holds one run: ``config.yaml`` describes the fit that
wrote its checkpoints and ``summary/`` (docs/reliability.md). A new fit into a folder that holds a
run is refused unless it resumes one of the folder's checkpoints (``--ckpt_path``) or starts over
(``--overwrite true``, which clears the old run first). ``cli.py`` calls :func:`prepare_run_folder`,
:func:`check_data_source` and :func:`check_scan2cad_paths` on the parsed config, before LightningCLI
instantiates anything.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def as_list(value) -> list:
    """A config value that may be one item, a list or unset, as a list."""
    if value is None or isinstance(value, bool):
        return []
    return list(value) if isinstance(value, list) else [value]


class UsageError(RuntimeError):
    """A command that cannot run as given; the message says what to change (``cli.py`` prints it
    alone)."""


class RunFolderInUse(UsageError):
    """A ``fit`` (or ``demo``/``ablation_sweep``) would write into a folder that holds another
    run."""


def check_data_source(data) -> None:
    """The datamodule's ``source``/``shapenet_root`` checked before anything is built (the
    datamodule checks them too, but an error raised while jsonargparse instantiates it arrives
    buried in a traceback)."""
    init_args = getattr(data, "init_args", None)
    if init_args is None or "source" not in init_args or "shapenet_root" not in init_args:
        return
    import os

    from datamodules.deepddf_views import data_source

    root = init_args["shapenet_root"]
    if root is not None and str(root) == "." and os.environ.get("SHAPENET_ROOT") == "":
        root = None  # SHAPENET_ROOT= (set, empty) reaches the config as the working directory
    try:
        data_source(init_args["source"], root)
    except ValueError as error:
        raise UsageError(str(error)) from None


PRETRAINED_VARIABLE = "TRANSPOSER_CHECKPOINT"
"""The environment variable the fine-tuning configs read ``model.init_args.init_weights`` from."""


def _init_arguments(component, class_name: str) -> dict | None:
    """The arguments of a model or data config of the class ``class_name`` (``init_args`` over the
    ``dict_kwargs`` that a checkpoint's hyper-parameters arrive in); None for another class."""
    if not str(getattr(component, "class_path", "")).endswith(f".{class_name}"):
        return None
    init_args = getattr(component, "init_args", None)
    init_args = dict(vars(init_args)) if init_args is not None else {}
    extra = dict(getattr(component, "dict_kwargs", None) or {})
    return {**init_args, **{k: v for k, v in extra.items() if init_args.get(k) is None}}


def check_scan2cad_paths(model, data) -> None:
    """A Scan2CAD run's files checked before anything is built: the data paths, and the TransPoser
    checkpoint a fine-tune starts from (``init_weights``, when the model's frozen DeepDDF is not
    given otherwise). The module and the datamodule check them too, but the module's error arrived
    inside a jsonargparse traceback and the datamodule's after the trainer and wandb were built. One
    :class:`UsageError` names every unset or missing path, its config field and the environment
    variable the fine-tuning configs read it from."""
    data_arguments = _init_arguments(data, "Scan2CADDataModule")
    if data_arguments is None:
        return
    from datamodules.scan2cad import PATHS, path_problems

    problems = []
    arguments = _init_arguments(model, "TransPoserModule")
    if (
        arguments is not None
        and arguments.get("deepddf_network") is None
        and arguments.get("deepddf_checkpoint") is None
    ):
        path, variable = arguments.get("init_weights"), f"${PRETRAINED_VARIABLE}"
        if path is None or str(path) == "":
            problems.append(f"model.init_args.init_weights is not set ({variable})")
        elif not Path(path).is_file():
            problems.append(
                f"model.init_args.init_weights = {path} does not exist ({variable}: the TransPoser "
                "checkpoint trained on synthetic trajectories that fine-tuning starts from, "
                "python cli.py fit --config configs/transposer_<category>.yaml)"
            )
    problems += path_problems({name: data_arguments.get(name) for name in PATHS})
    if problems:
        raise UsageError(
            "the Scan2CAD run needs ScanNet, Scan2CAD, ShapeNet and (to start a fine-tune) a "
            "pretrained TransPoser on disk: " + "; ".join(problems)
        )


RESUME_NAMES = ("last", "best", "hpc", "registry")
"""``--ckpt_path`` values that Lightning resolves to a checkpoint of the run's own callbacks."""
RUN_FILES = ("config.yaml", "summary/val_history.jsonl")
"""Files that show a folder holds a run, besides checkpoints."""
CLEARED = ("summary", "predictions")
"""Folders of a run that ``--overwrite true`` deletes (with the checkpoints and ``config*.yaml``);
logger folders (``wandb/``, ``lightning_logs/``) stay: they name each run apart."""


def run_evidence(folder: Path | None, checkpoint_dirs: list[Path]) -> list[Path]:
    """What shows that a run lives here: ``config.yaml`` and ``summary/val_history.jsonl`` of
    ``folder`` (the run's log folder; None for versioned loggers, a folder per run) and the
    ``*.ckpt`` files of ``checkpoint_dirs``."""
    found = (
        [Path(folder) / name for name in RUN_FILES if (Path(folder) / name).is_file()]
        if folder
        else []
    )
    for directory in map(Path, checkpoint_dirs):
        found += sorted(directory.glob("*.ckpt")) if directory.is_dir() else []
    return found


def clear_run(folder: Path | None, checkpoint_dirs: list[Path]) -> list[Path]:
    """Delete a run: the ``*.ckpt`` files of ``checkpoint_dirs`` (nothing else there), and
    ``summary/``, ``predictions/`` and ``config*.yaml`` of ``folder``. Returns what went."""
    import shutil

    removed = []
    for directory in map(Path, checkpoint_dirs):
        for checkpoint in sorted(directory.glob("*.ckpt")) if directory.is_dir() else []:
            checkpoint.unlink()
            removed.append(checkpoint)
    if folder is not None:
        folder = Path(folder)
        for name in CLEARED:
            if (folder / name).is_dir():
                shutil.rmtree(folder / name)
                removed.append(folder / name)
        for config in sorted(folder.glob("config*.yaml")):
            config.unlink()
            removed.append(config)
    return removed


def _in_use_message(
    root: Path, evidence: list[Path], checkpoint_dirs: list[Path], ckpt_path
) -> str:
    shown = ", ".join(
        str(path.relative_to(root)) if path.is_relative_to(root) else str(path)
        for path in evidence[:4]
    ) + (", …" if len(evidence) > 4 else "")
    checkpoints = [path for path in evidence if path.suffix == ".ckpt"]
    last = next((path for path in checkpoints if path.name == "last.ckpt"), None)
    last = last or (
        max(checkpoints, key=lambda path: path.stat().st_mtime) if checkpoints else None
    )
    other = (
        ""
        if not ckpt_path
        else "--ckpt_path last finds no last.ckpt there (a run stopped before its epoch-end "
        "checkpoint?), so Lightning would start a fresh run; "
        if str(ckpt_path) == "last"
        else f"--ckpt_path {ckpt_path} is not one of its checkpoints, so this would not resume it; "
    )
    resume = (
        f"  to resume it:      add --ckpt_path {last}\n"
        if last
        else f"  (it has no checkpoint in {', '.join(map(str, checkpoint_dirs))} to resume from)\n"
    )
    return (
        f"{root} already holds a run ({shown}): {other}a new fit there would mix its checkpoints "
        f"and history with the old run's.\n{resume}  to start over:     add --overwrite true "
        "(deletes its checkpoints, summary/, predictions/ and config*.yaml)\n  to keep both:      "
        "choose another --trainer.default_root_dir"
    )


def _checkpoint_step(path: Path) -> int | None:
    """The ``global_step`` stored in a Lightning checkpoint, read without loading its tensors."""
    import torch

    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=False, mmap=True)
    except (RuntimeError, OSError, ValueError):
        return None
    return checkpoint.get("global_step")


def trim_history(path: Path, step: int) -> int:
    """Drop the records of the JSON-lines history ``path`` whose ``step`` lies beyond ``step``
    (validations of a run's future that a resume from an earlier checkpoint replays); returns how
    many went."""
    from reports.files import write_text_atomic

    if not path.is_file():
        return 0
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    kept = []
    for line in lines:
        try:
            record = json.loads(line)
        except json.JSONDecodeError:  # a torn last line of an interrupted append: not a record
            continue
        if not isinstance(record.get("step"), int) or record["step"] <= step:
            kept.append(line)
    if len(kept) < len(lines):
        write_text_atomic(path, "".join(line + "\n" for line in kept))
    return len(lines) - len(kept)


def is_rank_zero() -> bool:
    """Whether this process is the first of its run (Lightning's DDP children re-run the command
    with ``LOCAL_RANK`` set; other launchers set ``RANK``, ``SLURM_PROCID`` or ``NODE_RANK``)."""
    import os

    return all(
        os.environ.get(name, "0") in ("0", "")
        for name in ("RANK", "LOCAL_RANK", "SLURM_PROCID", "NODE_RANK")
    )


def _log_folder(trainer: dict, root: Path) -> Path | None:
    """Where ``config.yaml`` and ``summary/`` of a run go (``trainer.log_dir``): the first logger's
    ``save_dir``, ``root`` without a logger, None for versioned loggers (TensorBoard, CSV: a folder
    per run)."""
    logger = trainer.get("logger")
    if logger is False:
        return root
    loggers = as_list(logger)
    if not loggers or loggers[0].class_path.endswith(("TensorBoardLogger", "CSVLogger")):
        return None
    save_dir = (getattr(loggers[0], "init_args", None) or {}).get("save_dir")
    return Path(save_dir) if save_dir else root


def prepare_run_folder(trainer: dict, ckpt_path, overwrite: bool) -> None:
    """Before a ``fit``: refuse a folder that holds another run (:class:`RunFolderInUse`), clear it
    when ``overwrite``, or, when resuming one of its checkpoints, drop the history that lies past
    it."""
    root = Path(trainer["default_root_dir"] or ".")
    checkpoint_dirs = [
        Path(callback.init_args["dirpath"])
        for callback in as_list(trainer.get("callbacks"))
        if callback.class_path.endswith("ModelCheckpoint") and callback.init_args.get("dirpath")
    ]
    checkpoint_dirs = list(dict.fromkeys(checkpoint_dirs)) or [root / "checkpoints"]
    folder = _log_folder(trainer, root)
    evidence = run_evidence(folder, checkpoint_dirs)
    own_dirs = {directory.resolve() for directory in checkpoint_dirs}
    if ckpt_path is None and list(root.glob("hpc_ckpt_*.ckpt")):
        ckpt_path = "hpc"  # Lightning resumes a requeued SLURM job from it
    resumes = ckpt_path is not None and (
        str(ckpt_path).split(":")[0] in RESUME_NAMES or Path(ckpt_path).resolve().parent in own_dirs
    )
    if (
        str(ckpt_path) == "last"
        and evidence
        and not any((d / "last.ckpt").is_file() for d in checkpoint_dirs)
    ):
        raise RunFolderInUse(_in_use_message(root, evidence, checkpoint_dirs, ckpt_path))
    if resumes and overwrite:
        raise RunFolderInUse(
            f"--overwrite true would delete the checkpoint that --ckpt_path {ckpt_path} resumes "
            "from: resume without --overwrite, or start over without --ckpt_path"
        )
    if resumes:
        step = _checkpoint_step(Path(ckpt_path)) if Path(ckpt_path).is_file() else None
        if step is not None and folder is not None:
            history = folder / "summary" / "val_history.jsonl"
            dropped = trim_history(history, step)
            if dropped:
                print(
                    f"resuming from step {step}: dropped {dropped} later record(s) of {history}",
                    file=sys.stderr,
                )
        return
    if not evidence:
        return
    if not overwrite:
        raise RunFolderInUse(_in_use_message(root, evidence, checkpoint_dirs, ckpt_path))
    removed = clear_run(folder, checkpoint_dirs)
    print(
        f"--overwrite true: removed {len(removed)} item(s) of the previous run in {root}",
        file=sys.stderr,
    )
