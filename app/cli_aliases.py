"""The ablation switches' command-line aliases, rewritten to the one place the switches live before
LightningCLI parses the arguments (``cli.py``)."""

from __future__ import annotations

from networks.transposer_config import ablation_switches

ABLATION_SWITCHES = ablation_switches()
"""TransPoser's ablation switches (and the gradient-informed latent step's length, not in the
paper): set in ``model.init_args.network`` (:class:`TransPoserConfig`), the one place they live;
``--model.<switch>`` and ``--model.init_args.<switch>`` are accepted as aliases."""


def resolve_aliases(argv: list[str]) -> list[str]:
    """``argv`` with every alias of an ablation switch (``--model.use_decoder false``,
    ``--model.init_args.use_decoder=false``) rewritten to ``--model.init_args.network.use_decoder``.

    Raises:
        ValueError: when one switch is given twice with different values, in any spelling, e.g.
            ``--model.use_decoder false --model.init_args.network.use_decoder true`` (the CLI
            reports it as a usage error).
    """
    canonical = {
        f"--model.{p}{name}": f"--model.init_args.network.{name}"
        for name in ABLATION_SWITCHES
        for p in ("", "init_args.", "init_args.network.")
    }
    out, seen, index = [], {}, 0
    while index < len(argv):
        token = argv[index]
        key, has_value, value = token.partition("=")
        if key not in canonical:
            out.append(token)
            index += 1
            continue
        if not has_value:
            if index + 1 >= len(argv):
                raise ValueError(f"{key} needs a value")
            value, index = argv[index + 1], index + 1
        target = canonical[key]
        normalised = value.strip().lower()
        if target in seen and seen[target][1] != normalised:
            raise ValueError(
                f"conflicting values for {target}: {seen[target][0]} {seen[target][1]} and {key} "
                f"{value}"
            )
        seen[target] = (key, normalised)
        out.append(f"{target}={value}")
        index += 1
    return out
