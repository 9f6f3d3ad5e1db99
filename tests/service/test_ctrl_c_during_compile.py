"""Ctrl-C during a compile comes out as KeyboardInterrupt, even when it lands in a C callback.

The callback here is libc's qsort calling a Python comparison through ctypes, the same path
as llvmlite's object-cache notification: an exception raised inside it is printed and
dropped by ctypes, which is how a real Ctrl-C during a cold numba compile got lost.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys

import pytest

from bfc.common.interrupts import compiling

pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")

_COMPARE = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_int),
                            ctypes.POINTER(ctypes.c_int))


def _sort_with_a_signal_inside_the_callback() -> None:
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    values = (ctypes.c_int * 3)(3, 1, 2)
    sent = []

    def compare(a, b) -> int:
        if not sent:
            sent.append(True)
            os.kill(os.getpid(), signal.SIGINT)  # handled at the next bytecode, still in here
        return a[0] - b[0]

    libc.qsort(values, 3, ctypes.sizeof(ctypes.c_int), _COMPARE(compare))
    # Here the interrupt was dropped by ctypes (that comparison returned 0, so the order of
    # ``values`` is not to be relied on): qsort returned normally.


def test_an_interrupt_swallowed_by_a_c_callback_still_interrupts() -> None:
    with pytest.raises(KeyboardInterrupt), compiling():
        _sort_with_a_signal_inside_the_callback()


def test_the_failure_that_follows_a_swallowed_interrupt_is_reported_as_the_interrupt() -> None:
    with pytest.raises(KeyboardInterrupt), compiling():
        _sort_with_a_signal_inside_the_callback()
        raise RuntimeError("no compiled object yet")  # what numba raises next


def test_without_a_signal_errors_pass_through_and_the_handler_is_restored() -> None:
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(RuntimeError, match="compiled"), compiling():
        raise RuntimeError("no compiled object yet")
    assert signal.getsignal(signal.SIGINT) is before
    with compiling():
        pass


def test_without_the_guard_the_interrupt_is_lost(monkeypatch: pytest.MonkeyPatch) -> None:
    """The control, which shows the tests above can fail: without ``compiling()``, ctypes
    hands the KeyboardInterrupt to sys.unraisablehook and qsort returns normally."""
    dropped: list[type] = []
    monkeypatch.setattr(sys, "unraisablehook", lambda hook: dropped.append(hook.exc_type))
    _sort_with_a_signal_inside_the_callback()  # returns: nothing was raised here
    assert dropped == [KeyboardInterrupt]
