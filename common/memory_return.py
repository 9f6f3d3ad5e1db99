"""Giving freed heap memory back to the system (pure; no service or Zenoh import).

glibc keeps what other threads (Zenoh's, the apply pool's) free in their own arenas, so a
process that took big messages stays big long after it handled them;
:func:`give_back_memory` returns those free pages (coordinator/service/event_queue.py calls it
after big queries, and once a minute anyway).
"""

from __future__ import annotations

import ctypes


def give_back_memory() -> None:
    """Return the heap's free pages to the system (glibc's ``malloc_trim``; else nothing)."""
    try:
        ctypes.CDLL(None).malloc_trim(0)
    except (OSError, AttributeError):
        pass
