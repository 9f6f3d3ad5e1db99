"""Trace-factor (lambda) schedules of the TD variants (method §4.6)."""

from __future__ import annotations

#: c of lambda_g = c / (c + g), method §4.6's (common/parameters.py: critic.lambda_constant).
LAMBDA_CONSTANT = 10000.0


def lambda_td_lambda(generation: int, constant: float = LAMBDA_CONSTANT) -> float:
    """TD(lambda): 1 at g = 0, then c / (c + g), c = 10000 by default (0.625 at g = 5999)."""
    if generation <= 0:
        return 1.0
    return constant / (constant + generation)


def lambda_td0(generation: int, constant: float = LAMBDA_CONSTANT) -> float:
    """TD(0): 1 at g = 0 (the tables are empty, so nothing to bootstrap on), then 0.
    ``constant`` is unused; every schedule takes it, so that they are interchangeable."""
    return 1.0 if generation <= 0 else 0.0


def lambda_td1(generation: int, constant: float = LAMBDA_CONSTANT) -> float:
    """TD(1): always 1 (Monte Carlo targets)."""
    return 1.0


SCHEDULES = {"td_lambda": lambda_td_lambda, "td0": lambda_td0, "td1": lambda_td1}
