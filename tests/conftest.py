"""What every test shares: the ``variant`` fixture, the Hypothesis profiles, the rule that a
test starting a process says so, and one warm-up of numba's kernel cache per session.

Markers (pyproject.toml): ``integration`` tests start real processes (coordinators, workers,
Chromium); ``slow`` tests are left out of the contributor's check, ``pytest -m "not slow"``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
from hypothesis import settings

from bfc.coordinator.critics import VARIANTS, VariantSpec

# Two Hypothesis profiles: "thorough" (CI, and whoever asks for it) runs each property test's
# full number of examples, "quick" a fifth of them. tests/support/examples.py scales each
# test's count by the loaded profile's max_examples / 100.
settings.register_profile("thorough", max_examples=100, deadline=None)
settings.register_profile("quick", max_examples=20, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE")
                      or ("thorough" if os.environ.get("CI") else "quick"))


@pytest.fixture(params=list(VARIANTS))
def variant(request: pytest.FixtureRequest) -> VariantSpec:
    """Each registered variant's spec, in Table 1 order."""
    return VARIANTS[request.param]


@pytest.fixture(autouse=True)
def _processes_are_declared(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch):
    """Fail a test that starts a Python interpreter, a bfc command, Chromium or a network
    namespace without the ``integration`` marker, so that the marker stays true. Tools
    (git, ldconfig) do not count."""
    started: list[str] = []
    original = subprocess.Popen.__init__

    def recording_init(self, args, *rest, **options):
        words = [args] if isinstance(args, (str, bytes, os.PathLike)) else list(args)
        program = os.path.basename(str(words[0]).split()[0]) if words else ""
        if (str(words[0]) == sys.executable or program.startswith(("python", "bfc-"))
                or "chromium" in program or program == "ip"):
            started.append(" ".join(str(word) for word in words[:4]))
        original(self, args, *rest, **options)

    monkeypatch.setattr(subprocess.Popen, "__init__", recording_init)
    yield
    if started and request.node.get_closest_marker("integration") is None:
        pytest.fail(f"started {started[0]!r} but is not marked integration", pytrace=False)


def pytest_sessionstart(session: pytest.Session) -> None:
    """Compile (or load) every variant's kernels once, before any test or xdist worker runs,
    so no two processes compile the same kernel and no test's time limit includes a compile.
    About 50 s on a cold cache (a fresh clone), 2 s warm."""
    if os.environ.get("PYTEST_XDIST_WORKER") or os.environ.get("BFC_TESTS_SKIP_WARM_UP"):
        return
    from bfc.coordinator.critics import variant_names
    from bfc.coordinator.warm_up import warm_up

    began = time.monotonic()
    warm_up(list(variant_names()))
    seconds = time.monotonic() - began
    if seconds > 10:
        reporter = session.config.pluginmanager.get_plugin("terminalreporter")
        if reporter is not None:
            reporter.write_line(f"numba kernels compiled in {seconds:.0f} s (a cold cache); "
                                "later sessions load them")
