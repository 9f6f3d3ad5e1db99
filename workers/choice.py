"""Which coordinator a worker serves: every one it can see, none that does not answer.

A liveliness token ``bfc/<exp>/coordinator`` is what a worker finds coordinators by, and
anyone who can reach the network can declare one. So a worker is not captured by the first
token it sees: :class:`CoordinatorChoice` keeps every experiment in view (or only the one it
was pinned to with ``--experiment``), picks the first that is not backed off, and backs off
an experiment whose coordinator did not answer or refused the worker, for a delay that
doubles with each failure (up to MAX_BACKOFF_SECONDS) and is jittered, so that many workers
do not come back in step. An answer resets it. Pure bookkeeping with an explicit clock.
"""

from __future__ import annotations

import random
from dataclasses import dataclass

FIRST_BACKOFF_SECONDS = 0.5
MAX_BACKOFF_SECONDS = 30.0


@dataclass
class _Backoff:
    until: float
    delay: float


class CoordinatorChoice:
    def __init__(self, pinned: str | None = None, jitter: random.Random | None = None) -> None:
        self.pinned = pinned
        self._jitter = jitter or random.Random()
        self._backoffs: dict[str, _Backoff] = {}

    def pick(self, found: list[str], now: float) -> str | None:
        """The experiment to serve among those whose coordinator token was ``found``."""
        candidates = sorted(set(found) if self.pinned is None else set(found) & {self.pinned})
        for experiment in candidates:
            backoff = self._backoffs.get(experiment)
            if backoff is None or backoff.until <= now:
                return experiment
        return None

    def failed(self, experiment: str, now: float) -> float:
        """The coordinator of ``experiment`` did not answer or refused: back it off; returns
        the delay."""
        previous = self._backoffs.get(experiment)
        delay = FIRST_BACKOFF_SECONDS if previous is None else min(
            MAX_BACKOFF_SECONDS, previous.delay * 2)
        jittered = delay * self._jitter.uniform(0.5, 1.5)
        self._backoffs[experiment] = _Backoff(now + jittered, delay)
        return jittered

    def answered(self, experiment: str) -> None:
        self._backoffs.pop(experiment, None)

    def next_try(self, now: float) -> float:
        """Seconds until some backed-off experiment may be tried again (at most 1)."""
        waits = [backoff.until - now for backoff in self._backoffs.values()]
        return max(0.05, min([1.0, *waits]))
