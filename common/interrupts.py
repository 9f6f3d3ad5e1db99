"""Ctrl-C while numba compiles: make it the interrupt it was, not a numba error.

SIGINT raises KeyboardInterrupt in whatever Python code runs next on the main thread. During a
cold compile that is often llvmlite's object-cache callback, which is called from C through
ctypes: there the exception is printed as "Exception ignored" and dropped, and numba is left
with a library that has no compiled object, so the compile fails a moment later with
``RuntimeError: no compiled object yet``. The user pressed Ctrl-C and gets a crash, and the
run is not marked interrupted. :func:`compiling` records the signal, so that any failure
after it (or none: the interrupt may have been swallowed whole) comes out as
KeyboardInterrupt, which the callers already handle.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def compiling() -> Iterator[None]:
    """Run numba compiles (or cache loads) in this block; a SIGINT inside it always ends the
    block with KeyboardInterrupt. Off the main thread, where no signal is delivered, it does
    nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    interrupted = False

    def record(signum: int, frame: object) -> None:
        nonlocal interrupted
        interrupted = True
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, record)
    try:
        yield
    except Exception:
        if interrupted:
            raise KeyboardInterrupt from None
        raise
    finally:
        signal.signal(signal.SIGINT, previous)
    if interrupted:  # swallowed inside a C callback, and the compile went on to finish
        raise KeyboardInterrupt
