"""Trace-factor (lambda) schedules of the TD variants (SPEC 4.6)."""

from __future__ import annotations


def lambda_td_lambda(generation: int) -> float:
    """TD(lambda): 1 at g = 0, then 10000 / (10000 + g) (0.625 at g = 5999)."""
    if generation <= 0:
        return 1.0
    return 10000.0 / (10000.0 + generation)


def lambda_td0(generation: int) -> float:
    """TD(0): 1 at g = 0 (the tables are empty, so nothing to bootstrap on), then 0."""
    return 1.0 if generation <= 0 else 0.0


def lambda_td1(generation: int) -> float:
    """TD(1): always 1 (Monte Carlo targets)."""
    return 1.0


SCHEDULES = {"td_lambda": lambda_td_lambda, "td0": lambda_td0, "td1": lambda_td1}
