"""Shipped weights: Lightning checkpoints cut down to what loading and testing need, and their
checksums.

``make reproduce`` trains the tiny models and exports them into ``weights/tiny/``; ``make demo``
checks them against ``weights/tiny/SHA256SUMS`` before using them. From the command line::

    python -m app.shipped_weights export CHECKPOINT OUT   # OUT: the reduced checkpoint
    python -m app.shipped_weights checksums FOLDER        # FOLDER/SHA256SUMS of its *.ckpt
    python -m app.shipped_weights verify FOLDER           # every listed file present and matching

An exported checkpoint keeps :data:`KEPT` (weights, hyper-parameters, the datamodule's
hyper-parameters, DeepDDF's ``initial_latents``, and how far the run trained) and drops the
optimiser states, loops, callbacks and schedulers: it loads with ``load_from_checkpoint`` and tests
with ``cli.py test --ckpt_path``, but a fit cannot resume from it.
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

import torch

from app.run_folders import UsageError
from reports.files import atomic_file, write_text_atomic

KEPT = (
    "state_dict",
    "hyper_parameters",
    "hparams_name",
    "datamodule_hyper_parameters",
    "datamodule_hparams_name",
    "pytorch-lightning_version",
    "initial_latents",
    "epoch",
    "global_step",
)
"""The checkpoint entries an export keeps (those present); ``epoch``/``global_step`` only say how
long it trained."""
CHECKSUMS = "SHA256SUMS"


class WeightsError(UsageError):
    """Shipped weights that are missing or differ from their checksums; the message names the
    file."""


def export_weights(checkpoint: str | Path, out: str | Path) -> Path:
    """Write the entries :data:`KEPT` of the Lightning ``checkpoint`` to ``out`` (atomically);
    returns ``out``."""
    full = torch.load(checkpoint, map_location="cpu", weights_only=False)
    missing = [key for key in ("state_dict", "hyper_parameters") if key not in full]
    if missing:
        raise ValueError(
            f"{checkpoint}: not a Lightning checkpoint with hyper-parameters (no "
            f"{', '.join(missing)})"
        )
    reduced = {key: full[key] for key in KEPT if key in full}
    with atomic_file(out) as temporary:
        torch.save(reduced, temporary)
    return Path(out)


def sha256(path: str | Path) -> str:
    """The hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_checksums(folder: str | Path, pattern: str = "*.ckpt") -> Path:
    """``folder/SHA256SUMS`` in ``sha256sum`` format (``<hash>  <name>``) for the files of
    ``folder`` matching ``pattern`` (atomically); ``sha256sum -c SHA256SUMS`` in ``folder`` checks
    it too."""
    folder = Path(folder)
    files = sorted(path for path in folder.glob(pattern) if path.is_file())
    if not files:
        raise WeightsError(f"{folder}: no {pattern} files to list in {CHECKSUMS}")
    return write_text_atomic(
        folder / CHECKSUMS, "".join(f"{sha256(path)}  {path.name}\n" for path in files)
    )


def read_checksums(folder: str | Path) -> dict[str, str]:
    """``{name: sha256}`` of ``folder/SHA256SUMS`` (``sha256sum`` format; a ``*`` before a name
    marks binary mode and is dropped)."""
    path = Path(folder) / CHECKSUMS
    if not path.is_file():
        raise WeightsError(
            f"{path}: no such file (the weights folder lists its files and their sha256 there)"
        )
    listed = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        digest, _, name = line.strip().partition(" ")
        name = name.strip().removeprefix("*")
        if len(digest) != 64 or not name:
            raise WeightsError(f"{path}:{number}: expected '<sha256>  <file name>', got {line!r}")
        listed[name] = digest.lower()
    return listed


def verify_weights(folder: str | Path) -> dict[str, str]:
    """Check every file listed in ``folder/SHA256SUMS`` exists and has that sha256; returns ``{name:
    sha256}``.

    Raises:
        WeightsError: no ``SHA256SUMS``, a listed file missing, or a file whose sha256 differs
            (naming the file and both hashes).
    """
    folder = Path(folder)
    listed = read_checksums(folder)
    for name, expected in listed.items():
        path = folder / name
        if not path.is_file():
            raise WeightsError(f"{path}: listed in {folder / CHECKSUMS} but missing")
        actual = sha256(path)
        if actual != expected:
            raise WeightsError(
                f"{path}: sha256 {actual} differs from {expected} listed in {folder / CHECKSUMS} "
                "(a changed or truncated file, e.g. a Git LFS pointer instead of the weights)"
            )
    return listed


def verify_if_listed(checkpoint: str | Path) -> None:
    """Check ``checkpoint`` against its folder's ``SHA256SUMS`` when that file lists it (the shipped
    weights); a checkpoint of a run folder, which no such file lists, is left alone.

    Raises:
        WeightsError: a listed checkpoint whose sha256 differs, naming the file and both hashes.
    """
    checkpoint = Path(checkpoint)
    if not (checkpoint.parent / CHECKSUMS).is_file():
        return
    expected = read_checksums(checkpoint.parent).get(checkpoint.name)
    if expected is not None and (actual := sha256(checkpoint)) != expected:
        raise WeightsError(
            f"{checkpoint}: sha256 {actual} differs from {expected} listed in "
            f"{checkpoint.parent / CHECKSUMS} (a changed or truncated file)"
        )


def main(argv: list[str] | None = None) -> None:
    """``export CHECKPOINT OUT``, ``checksums FOLDER``, ``verify FOLDER``."""
    parser = argparse.ArgumentParser(
        prog="python -m app.shipped_weights",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    commands = parser.add_subparsers(dest="command", required=True)
    export = commands.add_parser(
        "export", help="a checkpoint without optimiser states, loops or callbacks"
    )
    export.add_argument("checkpoint", type=Path)
    export.add_argument("out", type=Path)
    commands.add_parser("checksums", help="write FOLDER/SHA256SUMS").add_argument(
        "folder", type=Path
    )
    commands.add_parser("verify", help="check FOLDER against its SHA256SUMS").add_argument(
        "folder", type=Path
    )
    arguments = parser.parse_args(argv)
    if arguments.command == "export":
        out = export_weights(arguments.checkpoint, arguments.out)
        print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB) from {arguments.checkpoint}")
    elif arguments.command == "checksums":
        print(write_checksums(arguments.folder).read_text(), end="")
    else:
        for name, digest in verify_weights(arguments.folder).items():
            print(f"{name}: OK ({digest})")


if __name__ == "__main__":
    try:
        main()
    except UsageError as error:
        raise SystemExit(f"error: {error}") from None
