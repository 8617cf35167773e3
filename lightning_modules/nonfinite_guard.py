"""No non-finite step, no non-finite checkpoint.

Policy (both modules): a training step whose loss or gradients are not finite is skipped (no
backward or no optimiser step), with a warning naming the batch's instances and the iteration, and
counted (``train/skipped_steps``); after ``max_consecutive`` skipped steps in a row the run stops
with a ``FloatingPointError`` (a non-zero exit) that names the last one. A checkpoint whose state
holds a non-finite tensor is refused before it is written (:func:`check_finite_state`), so the last
good checkpoint stays intact.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable

import torch

logger = logging.getLogger(__name__)


def finite_gradients(parameters: Iterable[torch.nn.Parameter]) -> bool:
    """Whether every existing gradient is finite, read back once: the gradients' total norm is
    finite (a norm that overflows, from gradients beyond ~1e19, counts as non-finite too)."""
    gradients = [p.grad for p in parameters if p.grad is not None]
    if not gradients:
        return True
    norms = torch.stack(
        [torch.linalg.vector_norm(g.detach(), dtype=torch.float32) for g in gradients]
    )
    return bool(torch.isfinite(torch.linalg.vector_norm(norms)))


def nonfinite_tensors(state: dict) -> list[str]:
    """The names of the non-finite floating-point tensors in a (nested) state dict or checkpoint."""
    found = []

    def visit(value, name: str) -> None:
        if isinstance(value, torch.Tensor):
            if value.is_floating_point() and not bool(torch.isfinite(value).all()):
                found.append(name)
        elif isinstance(value, dict):
            for key, item in value.items():
                visit(item, f"{name}.{key}" if name else str(key))
        elif isinstance(value, (list, tuple)):
            for index, item in enumerate(value):
                visit(item, f"{name}[{index}]")

    visit(state, "")
    return found


def check_finite_state(checkpoint: dict) -> None:
    """Raise ``FloatingPointError`` naming the tensors if the checkpoint's model or optimiser state
    holds a non-finite value (call from ``on_save_checkpoint``: the file is then never written)."""
    bad = nonfinite_tensors(
        {
            "state_dict": checkpoint.get("state_dict", {}),
            "optimizer_states": checkpoint.get("optimizer_states", []),
        }
    )
    if bad:
        raise FloatingPointError(
            "refusing to save a checkpoint with non-finite tensors: "
            f"{', '.join(bad[:8])}{' …' if len(bad) > 8 else ''} ({len(bad)} in all)"
        )


class NonFiniteGuard:
    """Counts skipped steps and stops the run after ``max_consecutive`` in a row.

    Args:
        max_consecutive: skipped steps in a row that stop the run (≥ 1).
    """

    def __init__(self, max_consecutive: int = 10):
        if max_consecutive < 1:
            raise ValueError(f"max_consecutive must be at least 1, got {max_consecutive}")
        self.max_consecutive = max_consecutive
        self.consecutive = 0
        self.skipped = 0

    def step_taken(self) -> None:
        self.consecutive = 0

    def skip(self, what: str, where: str) -> None:
        """Record a skipped step: ``what`` was not finite (``"loss"``, ``"gradient"``) at ``where``
        (the batch's instances, the iteration). Raises ``FloatingPointError`` after
        ``max_consecutive`` in a row."""
        self.consecutive += 1
        self.skipped += 1
        message = (
            f"non-finite {what} at {where}: step skipped ({self.consecutive} in a row, "
            f"{self.skipped} in all)"
        )
        if self.consecutive >= self.max_consecutive:
            raise FloatingPointError(
                f"{message}; stopping after {self.max_consecutive} skipped steps in a row (the "
                "last checkpoint holds the last good state)"
            )
        logger.warning(message)


class SkipNonFiniteSteps:
    """Mixin for an automatically optimised ``LightningModule`` with a :class:`NonFiniteGuard` in
    ``self.nonfinite``: ``training_step`` calls :meth:`remember_step`, and the optimiser step is
    skipped (no gradient: Adam leaves every parameter and its state alone) when the loss or a
    gradient is not finite on any process."""

    _step_context: tuple[bool, str] = (True, "")

    def remember_step(self, loss: torch.Tensor, batch_idx: int, instances: torch.Tensor) -> None:
        """Whether this step's ``loss`` is finite, and where the step is (for the skip's
        message)."""
        self._step_context = (
            bool(torch.isfinite(loss)),
            f"epoch {self.current_epoch}, batch {batch_idx}, instances {instances.tolist()}",
        )

    def on_before_optimizer_step(self, optimizer) -> None:
        loss_finite, where = self._step_context
        finite = loss_finite and finite_gradients(self.parameters())
        if self.trainer.strategy.reduce_boolean_decision(finite, all=True):
            self.nonfinite.step_taken()
            return
        optimizer.zero_grad(set_to_none=True)
        self.nonfinite.skip("loss" if not loss_finite else "gradient", where)


def guarded_manual_step(
    module,
    optimizer: torch.optim.Optimizer,
    loss: torch.Tensor,
    net: torch.nn.Module,
    good_buffers: list[torch.Tensor],
    where: Callable[[], str],
) -> bool:
    """One manually optimised step of ``net`` under the policy (module docstring): backward and
    ``optimizer.step()`` when the loss and then the gradients are finite on every process, and
    ``good_buffers`` (copies of ``net``'s buffers, e.g. BatchNorm statistics) updated to the new
    ones; otherwise no step, the buffers put back to ``good_buffers`` and the skip counted by
    ``module.nonfinite`` (a :class:`NonFiniteGuard`) at ``where()``. Returns whether the step was
    taken."""
    optimizer.zero_grad()
    decide = module.trainer.strategy.reduce_boolean_decision
    problem = None
    if not decide(bool(torch.isfinite(loss)), all=True):
        problem = "loss"
    else:
        module.manual_backward(loss)
        if not decide(finite_gradients(net.parameters()), all=True):
            problem = "gradient"
    if problem is not None:
        optimizer.zero_grad()
        for buffer, good in zip(net.buffers(), good_buffers, strict=True):
            buffer.copy_(good)
        module.nonfinite.skip(problem, where())
        return False
    optimizer.step()
    module.nonfinite.step_taken()
    for buffer, good in zip(net.buffers(), good_buffers, strict=True):
        good.copy_(buffer)
    return True
