"""numba's cache folder is keyed on exactly the kernels' sources (common/numba_cache.py), and the
kernel groups that compile in parallel (coordinator/kernel_groups.py) fill it with the
specialisations a run uses (issue 25)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from bfc.common.numba_cache import kernel_sources, source_digest
from bfc.coordinator import kernel_groups
from bfc.coordinator.app.progress import compile_line
from bfc.coordinator.critics import paper_variant_names

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    """A copy of bfc's three package folders, to edit."""
    for folder in ("common", "coordinator", "workers"):
        shutil.copytree(REPO / folder, tmp_path / folder,
                        ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


def _append(path: Path, text: str) -> None:
    path.write_text(path.read_text() + text)


def test_the_key_covers_the_kernel_modules_and_what_they_import() -> None:
    names = {str(path.relative_to(REPO)) for path in kernel_sources(REPO)}
    # kernels, and helpers they import (sensing from domain, special from dirichlet_fit,
    # ensemble_storage's column constants from the ensemble kernels)
    for name in ("common/domain.py", "common/sensing.py", "common/portable_math.py",
                 "common/rng.py", "common/constants.py", "coordinator/science/cem.py",
                 "coordinator/science/special.py", "coordinator/critics/ensemble_storage.py",
                 "coordinator/critics/plain_kernels.py", "coordinator/__init__.py",
                 "coordinator/science/__init__.py"):
        assert name in names
    for folder in ("coordinator/results/", "coordinator/app/", "coordinator/service/",
                   "coordinator/store/", "workers/"):
        assert not [name for name in names if name.startswith(folder)], folder
    assert "coordinator/warm_up.py" not in names  # it calls kernels, defines none


def test_an_edit_to_a_kernel_helper_changes_the_key(tree: Path) -> None:
    before = source_digest(tree)
    _append(tree / "common" / "sensing.py", "\n# an edit\n")  # imported by the rollout kernel
    after_helper = source_digest(tree)
    assert after_helper != before
    _append(tree / "coordinator" / "critics" / "ensemble_storage.py", "\nEXTRA = 1\n")
    assert source_digest(tree) != after_helper


def test_an_edit_to_a_results_module_keeps_the_key(tree: Path) -> None:
    before = source_digest(tree)
    for path in sorted((tree / "coordinator" / "results").glob("*.py"))[:3]:
        _append(path, "\n# an edit\n")
    _append(tree / "coordinator" / "app" / "launch.py", "\n# an edit\n")
    _append(tree / "coordinator" / "warm_up.py", "\n# an edit\n")
    assert source_digest(tree) == before


def test_a_new_kernel_anywhere_joins_the_key(tree: Path) -> None:
    """A results module that defines a kernel, and the module it imports, are then covered."""
    results = tree / "coordinator" / "results"
    kernel, helper = results / "fast_sums.txt", results / "helper_constants.txt"
    kernel, helper = kernel.with_suffix(".py"), helper.with_suffix(".py")  # new files
    before = source_digest(tree)
    helper.write_text("SCALE = 2.0\n")
    assert source_digest(tree) == before  # nothing compiled imports it yet
    kernel.write_text(textwrap.dedent("""\
        import numba

        from bfc.coordinator.results.helper_constants import SCALE


        @numba.njit(cache=True)
        def doubled(x):
            return x * SCALE
        """))
    with_kernel = source_digest(tree)
    assert with_kernel != before
    assert {kernel, helper, results / "__init__.py"} <= set(kernel_sources(tree))
    helper.write_text("SCALE = 3.0\n")
    assert source_digest(tree) != with_kernel


@pytest.mark.integration
def test_a_users_numba_cache_dir_wins(tmp_path: Path) -> None:
    program = ("import os, numba.core.config, bfc.common; "
               "print(os.environ['NUMBA_CACHE_DIR']); print(numba.core.config.CACHE_DIR)")
    environment = {key: value for key, value in os.environ.items()
                   if key != "NUMBA_CACHE_DIR"}
    own = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True,
                         check=True, env={**environment, "NUMBA_CACHE_DIR": str(tmp_path)})
    assert own.stdout.split() == [str(tmp_path), str(tmp_path)]
    keyed = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True,
                           check=True, env={**environment, "XDG_CACHE_HOME": str(tmp_path)})
    expected = str(tmp_path / "bfc" / "numba" / source_digest(REPO))
    assert keyed.stdout.split() == [expected, expected]


def test_the_plan_orders_groups_by_their_dependencies() -> None:
    groups = kernel_groups.plan(list(paper_variant_names()))
    names = [group.name for group in groups]
    assert len(names) == len(set(names))
    by_name = {group.name: group for group in groups}
    assert set(by_name["cem"].after) == {"sampling", "fit"}
    assert {f"critics:{name}" for name in paper_variant_names()} <= set(names)
    assert "rollout" in names
    # variants of one kernel family run one after another (the later ones load its kernels)
    assert by_name["critics:bidi_ens_td_lambda"].after == ()
    assert by_name["critics:bidi_ens_td0"].after == ("critics:bidi_ens_td_lambda",)
    ranks = kernel_groups.priorities(groups)
    assert ranks["fit"] == pytest.approx(by_name["fit"].cost + by_name["cem"].cost)
    assert ranks["fit"] > ranks["cem"] > 0


def test_the_compile_line() -> None:
    assert compile_line(3, 7, ["critics of bidi_ens_td_lambda", "CEM update"]) == (
        "compiling kernels: 3 of 7 (critics of bidi_ens_td_lambda, CEM update)")
    assert compile_line(7, 7, [], compiling=False) == "loading kernels: 7 of 7"


_COLD_START = """
import json, sys, time
from numba.core import event
from bfc.coordinator import warm_up as module

counts = {"groups": 0, "throwaway": 0}
phase = ["groups"]
original = module._throwaway_runs

def throwaway(names):
    phase[0] = "throwaway"
    original(names)

module._throwaway_runs = throwaway

class Counter(event.Listener):
    def on_start(self, compiled):
        counts[phase[0]] += 1
    def on_end(self, compiled):
        pass

lines = []
started = time.monotonic()
with event.install_listener("numba:compile", Counter()):
    module.warm_up(["bidi_ens_td_lambda"], processes=2,
                   on_progress=lambda *state: lines.append(state))
print(json.dumps({"counts": counts, "seconds": time.monotonic() - started,
                  "progress": lines}))
"""


@pytest.mark.integration
@pytest.mark.slow
def test_the_groups_compile_what_a_run_uses_on_two_processes(tmp_path: Path) -> None:
    """On an empty cache the groups compile on this process and a child; the throwaway run
    after them then compiles nothing, so the groups' synthetic inputs have a run's types."""
    done = subprocess.run([sys.executable, "-c", _COLD_START], capture_output=True, text=True,
                          check=True, timeout=1200,
                          env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")})
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["counts"]["throwaway"] == 0, result["counts"]
    assert result["counts"]["groups"] > 0
    progress = result["progress"]
    total = len(kernel_groups.plan(["bidi_ens_td_lambda"]))
    assert progress[-1][:2] == [total, total]
    assert any(state[3] for state in progress)  # it said it was compiling
    # two groups were in hand at once at some point: the child's and this process's
    assert max(len(state[2]) for state in progress) == 2
