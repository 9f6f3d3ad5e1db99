"""What checking remote workers costs the coordinator (coordinator/service/verification.py).

A checked result costs one rollout of its batch on the coordinator and a bit-for-bit compare
of the trajectories; handing a batch out under a lease token costs a copy of its encoded
bytes with the token written in. Measured on a real batch of a bidi_ens_td_lambda run 20
generations in, medians of ``--repeats`` (after warm-up), beside the apply (critics + CEM) of
one generation for scale. Prints JSON.

    python -m bench.spot_check [--repeats 200]
"""

from __future__ import annotations

import argparse
import json
import platform

from bench.messaging import _median_ms, real_batch
from bfc.common import protocol
from bfc.coordinator.service.rollout_threads import roll_out
from bfc.coordinator.service.verification import (
    PROBATION_RESULTS,
    SPOT_CHECK_FRACTION,
    same_trajectories,
)

EXPERIMENT = "ebenchspot1"


def measure(repeats: int) -> dict:
    batch, trajectories = real_batch()
    wire = protocol.BatchWire(EXPERIMENT, batch)
    copy = roll_out(batch)  # equal, in other buffers: the compare reads every byte
    token = "0123456789abcdef" * 2
    timings = {
        "rollout": _median_ms(lambda: roll_out(batch), repeats),
        "compare": _median_ms(lambda: same_trajectories(trajectories, copy), repeats),
        "lease_copy": _median_ms(lambda: wire.under(token), repeats),
        "encode_batch": _median_ms(lambda: protocol.encode_batch(EXPERIMENT, batch, token),
                                   repeats),
    }
    check_ms = timings["rollout"]["median_ms"] + timings["compare"]["median_ms"]
    return {
        "timings": timings,
        "check_ms": check_ms,
        "probation_results": PROBATION_RESULTS,
        "spot_check_fraction": SPOT_CHECK_FRACTION,
        "cpu_ms_per_remote_batch_on_probation": check_ms,
        "cpu_ms_per_remote_batch_after": check_ms * SPOT_CHECK_FRACTION
        + timings["lease_copy"]["median_ms"],
        "machine": {"python": platform.python_version(), "processor": platform.processor(),
                    "system": platform.platform()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200)
    print(json.dumps(measure(parser.parse_args().repeats), indent=2))


if __name__ == "__main__":
    main()
