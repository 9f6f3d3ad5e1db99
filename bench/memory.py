"""Peak RSS of a coordinator process holding many concurrent runs.

``python -m bench.memory --variants all --seeds 10`` is the child process: it imports what the
coordinator imports, loads every kernel of the chosen variants
(``bfc.coordinator.warm_up.warm_up``, as ``bfc-coordinator start`` does), opens a Zenoh peer
session (the coordinator's transport, with its runtime threads), then records a *baseline*. It
then constructs ``variants x seeds`` :class:`~bfc.coordinator.run.Run` objects of 6000
generations, drives each through two steps (generation 0 trained, its row logged: every critic
table and CEM array is allocated and written), and keeps each run's next batch encoded, as the
service's scheduler does. It prints one JSON line: ``ru_maxrss`` of ``getrusage(RUSAGE_SELF)``
(Linux: KiB), VmRSS and VmHWM.

The parent (:func:`measure`) runs the child and, when it held fewer runs than the target
(``--quick``), extrapolates linearly: baseline + target x (peak - baseline) / runs, labelled
``extrapolated``. The real coordinator also holds an SQLite connection and its row buffers
(small) and a progress display (off with ``--quiet``); they are not in this figure.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
from pathlib import Path

from bench.machine import REPO


def _status_kib(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return -1


def _maxrss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def child(variants: list[str], seeds: int) -> dict[str, object]:
    from bench.inprocess import plain_step
    from bench.messaging import free_port
    from bfc.common import protocol
    from bfc.coordinator.run import Run
    from bfc.coordinator.run_records import RunConfig
    from bfc.coordinator.service.zenoh_edge import coordinator_config, open_session
    from bfc.coordinator.warm_up import warm_up

    warm_up(variants)
    listen = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(coordinator_config(listen), listen)
    try:
        baseline = _maxrss_bytes()
        baseline_rss = _status_kib("VmRSS") * 1024
        runs = []
        held = []
        run_id = 0
        for variant in variants:
            for seed in range(seeds):
                run_id += 1
                run = Run(run_id, RunConfig(variant, seed=seed, sensing=0, generations=6000))
                plain_step(run)
                plain_step(run)
                held.append(protocol.encode_batch("ebenchmem", run.next_batch(), "0" * 32))
                runs.append(run)
        return {
            "variants": variants,
            "seeds": seeds,
            "runs": len(runs),
            "baseline_maxrss_bytes": baseline,
            "baseline_rss_bytes": baseline_rss,
            "ru_maxrss_bytes": _maxrss_bytes(),
            "vm_rss_bytes": _status_kib("VmRSS") * 1024,
            "vm_hwm_bytes": _status_kib("VmHWM") * 1024,
            "held_batch_bytes": sum(len(b) for b in held),
            "critic_table_bytes": sum(
                sum(a.nbytes for a in r.critic_tables.values()) for r in runs
            ),
        }
    finally:
        session.close()


def measure(variants: list[str], seeds: int, target_runs: int, label: str) -> dict[str, object]:
    """Run the child; report the measured peak and, if it held fewer runs, the extrapolation."""
    done = subprocess.run(
        [sys.executable, "-m", "bench.memory", "--variants", ",".join(variants),
         "--seeds", str(seeds)],
        cwd=REPO, capture_output=True, text=True, check=False, stdin=subprocess.DEVNULL,
        timeout=900,
    )
    if done.returncode != 0:
        raise RuntimeError(f"bench.memory child failed ({done.returncode}):\n{done.stderr[-3000:]}")
    result = json.loads(done.stdout.strip().splitlines()[-1])
    runs = int(result["runs"])
    per_run = (result["ru_maxrss_bytes"] - result["baseline_maxrss_bytes"]) / runs
    result.update(
        label=label,
        target_runs=target_runs,
        per_run_bytes=per_run,
        extrapolated=runs != target_runs,
        peak_rss_bytes_at_target=(
            result["ru_maxrss_bytes"]
            if runs == target_runs
            else result["baseline_maxrss_bytes"] + per_run * target_runs
        ),
    )
    return result


def measure_all(all_variants: list[str], quick: bool) -> dict[str, dict[str, object]]:
    """110 runs = 11 variants x 10 seeds, and 110 runs of the heaviest critics."""
    seeds = 1 if quick else 10
    heavy_seeds = 11 if quick else 110
    target = len(all_variants) * 10
    return {
        "mixed": measure(all_variants, seeds, target, f"{len(all_variants)} variants x 10 seeds"),
        "bidi_ens_td_lambda": measure(
            ["bidi_ens_td_lambda"], heavy_seeds, target, f"{target} x bidi_ens_td_lambda"
        ),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.memory", description=__doc__)
    parser.add_argument("--variants", default="all", help="comma-separated names, 'all' (the "
                        "paper's 11 rows) or 'extended' (every variant)")
    parser.add_argument("--seeds", type=int, default=10, help="runs per variant")
    args = parser.parse_args(argv)
    from bfc.coordinator.critics import paper_variant_names, variant_names

    sets = {"all": paper_variant_names(), "extended": variant_names()}
    names = sets.get(args.variants) or args.variants.split(",")
    print(json.dumps(child(names, args.seeds)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
