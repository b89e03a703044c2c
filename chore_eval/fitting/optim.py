"""One optimisation phase as the release runs it: Adam steps over weighted terms, with the release's
gradient accumulation, uniform loss decay and early-stop rules as switches
(``docs/fitter.md#schedules``).

Every stage of the fitter (H1–H3, O1–O3) is a call of :func:`run_phase` with a closure that returns the
phase's *weighted* terms for the current parameters. The runner sums them, multiplies the sum by the
phase's decay factor 1/(1+d) (:func:`release_decay`), back-propagates, and steps the optimiser;
``zero_grad`` runs once per block of 10 steps when accumulating (the release), else every step. It
records the undecayed weighted terms of the last step, the step count, whether it stopped early and the
time taken (:class:`PhaseResult`, written to ``k<view>.chore.json``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from chore_eval.fitting.fit_config import STEPS_PER_ITERATION

#: The phases of the two stages, in order.
PHASES = ("H1", "H2", "H3", "O1", "O2", "O3")


def release_decay(phase: str) -> Callable[[int], float]:
    """The release's factor 1/(1+d) for step ``k`` (0-based, counted within ``phase``).

    d is 1 in H1, H2 and O1; it/3 in H3 (outer iteration it = 2, 3, …); it − 19 in O2 (it = 20…69)
    and (it − 19)/5 in O3 (it = 70…), with one outer iteration per 10 steps. For shortened schedules
    the phase-relative iteration is kept, so the factor starts where the release's phase starts.
    """
    block = STEPS_PER_ITERATION
    table: dict[str, Callable[[int], float]] = {
        "H1": lambda k: 1.0,
        "H2": lambda k: 1.0,
        "H3": lambda k: (2 + k // block) / 3.0,
        "O1": lambda k: 1.0,
        "O2": lambda k: 1.0 + k // block,
        "O3": lambda k: (51 + k // block) / 5.0,
    }
    if phase not in table:
        raise ValueError(f"unknown phase {phase!r}; choose one of {', '.join(PHASES)}")
    d = table[phase]
    return lambda k: 1.0 / (1.0 + d(k))


def adam(params: list[torch.Tensor], lr: float) -> torch.optim.Adam:
    """torch's Adam (default betas 0.9, 0.999 and eps) over ``params`` at learning rate ``lr``, in its
    multi-tensor form: on the CPU torch runs those ``_foreach`` ops tensor by tensor, so the arithmetic is
    the per-tensor loop's, with fewer Python-level calls per step."""
    return torch.optim.Adam(params, lr=lr, foreach=True)


@dataclass(frozen=True)
class EarlyStop:
    """An early-stop rule for one phase.

    ``release``: stop when ``|L_prev − L|/L_prev < tol·L_prev``, L the decayed total of consecutive
    steps, checked at every step from step ``start`` (the release's rule; not scale-free).
    ``plateau``: every ``block`` steps compare the mean undecayed total of the last block with the
    block before; stop when the relative decrease is below ``tol`` ``patience`` times in a row, once
    ``min_steps`` steps are done. ``none``: never.
    """

    rule: str = "none"
    tol: float = 1e-3
    start: int = 0
    patience: int = 2
    min_steps: int = 0
    block: int = STEPS_PER_ITERATION


def early_stop_rule(rule: str, *, release_tol: float, plateau_tol: float, plateau_patience: int,
                    plateau_min_steps: int, release_start: int = 0) -> EarlyStop:
    """The :class:`EarlyStop` of a stage's ``early_stop`` setting (``release``, ``plateau`` or ``none``)."""
    if rule == "release":
        return EarlyStop("release", tol=release_tol, start=release_start)
    if rule == "plateau":
        return EarlyStop("plateau", tol=plateau_tol, patience=plateau_patience, min_steps=plateau_min_steps)
    return EarlyStop("none")


@dataclass
class PhaseResult:
    """What one phase did: ``losses`` the weighted, undecayed terms at its last step (and ``total`` their
    sum), ``first_losses`` at its first step, ``steps`` run, ``early_stop`` whether a rule ended it
    before its step budget, ``seconds`` wall time."""

    name: str
    steps: int = 0
    early_stop: bool = False
    losses: dict[str, float] = field(default_factory=dict)
    first_losses: dict[str, float] = field(default_factory=dict)
    total: float = float("nan")
    seconds: float = 0.0

    def to_dict(self) -> dict:
        return {"steps": self.steps, "early_stop": self.early_stop, "losses": self.losses,
                "first_losses": self.first_losses, "total": self.total, "seconds": round(self.seconds, 4)}


def run_phase(name: str, optimizer: torch.optim.Optimizer, steps: int,
              terms: Callable[[int], dict[str, torch.Tensor]], *, accumulate: bool = True,
              decay: Callable[[int], float] | None = None, early_stop: EarlyStop | None = None
              ) -> PhaseResult:
    """Run ``steps`` optimiser steps of phase ``name``.

    ``terms(k)`` returns the weighted scalar terms at step ``k`` (0-based within the phase) for the
    current parameters; an empty dict means nothing to optimise and ends the phase. ``decay(k)``
    multiplies their sum (default 1). See the module docstring for accumulation and early stops.
    """
    result = PhaseResult(name)
    rule = early_stop or EarlyStop()
    start = time.perf_counter()
    prev_decayed: float | None = None
    block_sum, block_count, prev_block, flat_blocks = 0.0, 0, None, 0
    for k in range(steps):
        if not accumulate or k % STEPS_PER_ITERATION == 0:
            optimizer.zero_grad(set_to_none=True)
        values = terms(k)
        if not values:
            break
        total = torch.stack([v.reshape(()) for v in values.values()]).sum()
        factor = 1.0 if decay is None else decay(k)
        (total * factor).backward()
        optimizer.step()
        result.losses = {key: float(v.detach()) for key, v in values.items()}
        if k == 0:
            result.first_losses = dict(result.losses)
        result.total = float(total.detach())
        result.steps = k + 1
        decayed = result.total * factor
        if rule.rule == "release":
            if prev_decayed is not None and k >= rule.start and prev_decayed != 0 and \
                    abs(prev_decayed - decayed) / prev_decayed < rule.tol * prev_decayed:
                result.early_stop = k + 1 < steps
                break
            prev_decayed = decayed
        elif rule.rule == "plateau":
            block_sum += result.total
            block_count += 1
            if block_count == rule.block:
                mean = block_sum / block_count
                if prev_block is not None:
                    decrease = (prev_block - mean) / max(abs(prev_block), 1e-12)
                    flat_blocks = flat_blocks + 1 if decrease < rule.tol else 0
                prev_block, block_sum, block_count = mean, 0.0, 0
                if flat_blocks >= rule.patience and k + 1 >= rule.min_steps:
                    result.early_stop = k + 1 < steps
                    break
        elif rule.rule != "none":
            raise ValueError(f"unknown early-stop rule {rule.rule!r}")
    result.seconds = time.perf_counter() - start
    return result
