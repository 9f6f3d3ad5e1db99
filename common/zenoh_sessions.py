"""Zenoh session set-up shared by the coordinator, its status query and the workers
(docs/design.md §2.1).

The one module of common/ that imports zenoh: the rover domain, the random streams and the
protocol never do, so a pure-core test needs no Zenoh.

Every session, whatever its configuration file says, caps what a peer can make it receive
(sizes measured on this machine with ``python -m bench.fuzz --sizes``):

- a whole message: :data:`MAX_MESSAGE_BYTES`, Zenoh's defragmentation limit;
- a query on a key the service serves: :data:`MAX_REQUEST_BYTES` on the work, status and run
  lease keys, :data:`MAX_RESULT_BYTES` on the result keys (Zenoh's low-pass filter drops a
  bigger one on arrival, so it never costs a Python callback; its querier gets no reply);
- no shared memory: Zenoh hands a same-host peer's shared-memory buffers over as they are, past
  both caps (measured: a 5 MiB query passed a 4 MiB cap with it, and was refused without);
- no admin space: an anonymous ``get("@/**")`` must learn nothing of the coordinator.
"""

from __future__ import annotations

import json
import logging
import os
import re
from pathlib import Path

import zenoh

from bfc.common import protocol
from bfc.common import run_protocol as rp
from bfc.common.endpoints import validate_endpoint
from bfc.common.errors import ConfigurationError

log = logging.getLogger("bfc.zenoh")

#: The largest message any session accepts. The largest legitimate ones are a joined
#: process's run reports and leases: each run in one carries its checkpoint, 15,963,987 bytes
#: for a combined-ensemble variant (bidi_ens_td_lambda, the biggest; trajwise_kalman
#: 1,244,923), the same at generation 0 and 6000. A joined process reports every run it holds
#: with its checkpoint on stopping, and leases as many on resuming: 48 runs under the default
#: --max-active-runs of a --procs process (4 per thread, 12 threads), 766 MB. So this stays at
#: 1 GiB (Zenoh's default, pinned here against a configuration file): a tighter cap needs
#: reports and leases split by size first. Batches travel the other way, to workers: 0.63 MB
#: a real one, 11.9 MB the largest the protocol allows (MAX_MEMBERS, MAX_EPISODES_PER_BATCH).
MAX_MESSAGE_BYTES = 2**30
#: A query on the result keys: a result of MAX_EPISODES_PER_BATCH (1024) episodes is
#: 1,331,506 bytes in docs/method.md's domain (a real batch's, 51 episodes, 66,594), a failure under
#: 3 KB. Experiment files may ask for more rovers and steps: a result is about episodes x
#: rovers x steps x 3 bytes, so 16 MiB leaves room (e.g. 201 episodes of 12 rovers for 2000
#: steps), and an experiment whose largest result would not fit is refused before it starts
#: (coordinator/app/experiment_file.py).
MAX_RESULT_BYTES = 16 * 2**20
#: A query on the work, status and run lease keys: a work request is 104 bytes, a run lease
#: request 118, a status query has no payload.
MAX_REQUEST_BYTES = 64 * 2**10


def session_config(mode: str, endpoint: str, config_file: Path | None = None) -> zenoh.Config:
    """A ``peer`` listening on, or a ``client`` connecting to, ``endpoint`` (after the
    optional file's settings), with multicast scouting off."""
    if mode not in ("peer", "client"):
        raise ValueError(f"mode must be peer or client, not {mode!r}")
    config = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    key = "listen/endpoints" if mode == "peer" else "connect/endpoints"
    config.insert_json5(key, json.dumps([validate_endpoint(endpoint)]))
    config.insert_json5("scouting/multicast/enabled", "false")
    for key, value in limits().items():
        config.insert_json5(key, json.dumps(value))
    return config


def limits() -> dict[str, object]:
    """The configuration keys (and values) that bound what a peer can make a session take."""
    requests = [protocol.key_work("*"), protocol.key_work("*", "*"), protocol.key_status("*"),
                rp.key_run_lease("*")]
    results = [protocol.key_result("*"), protocol.key_result("*", "*")]
    return {
        "transport/link/rx/max_message_size": MAX_MESSAGE_BYTES,
        "transport/shared_memory/enabled": False,
        "adminspace/enabled": False,
        "adminspace/permissions": {"read": False, "write": False},
        "low_pass_filter": [
            {"id": "bfc-requests", "flows": ["ingress"], "messages": ["query"],
             "key_exprs": requests, "size_limit": MAX_REQUEST_BYTES},
            {"id": "bfc-results", "flows": ["ingress"], "messages": ["query"],
             "key_exprs": results, "size_limit": MAX_RESULT_BYTES},
        ],
    }


def open_session(config: zenoh.Config, failure: str) -> zenoh.Session:
    """``zenoh.open(config)``; ConfigurationError starting with ``failure`` if it fails."""
    try:
        return zenoh.open(config)
    except zenoh.ZError as error:
        problem = ConfigurationError(f"{failure}: {user_words(str(error))}")
        problem.detail = str(error)  # zenoh's full text, with its source locations (--verbose)
        log.debug("%s: zenoh says: %s", failure, error)
        raise problem from None


def user_words(text: str) -> str:
    """Zenoh's error in the user's words: what failed and what to check. A client that reached
    nothing gets a checklist instead of ``Unable to connect to any of [Single(tcp/...)]``;
    other texts lose their Rust source locations (:func:`plain_error`)."""
    if "Unable to connect to any of" in text:
        return ("nothing answered there; check that a coordinator is running on that machine "
                "with this address as its --listen (host and port), and that no firewall "
                "blocks the port")
    return plain_error(text)


def plain_error(text: str) -> str:
    """Zenoh's error text without the Rust source locations of its build (``at /root/.cargo/
    .../orchestrator.rs:447.``), which say nothing to a user."""
    cleaned = re.sub(r"\s+at\s+\S+\.rs:\d+\.?", "", text)
    return re.sub(r"\s+", " ", cleaned).strip().rstrip("!.") or text


#: config keys that make a listening session check who connects (a password, a known key)
AUTHENTICATION_FILES = ("transport/auth/usrpwd/dictionary_file",
                        "transport/auth/pubkey/known_keys_file")


def checks_passwords(config: zenoh.Config) -> bool:
    """Does a session of ``config`` refuse clients it cannot authenticate: a usrpwd
    dictionary file (user:password lines), or pubkey authentication's known keys?"""
    for key in AUTHENTICATION_FILES:
        try:
            value = json.loads(config.get_json(key))
        except (zenoh.ZError, ValueError):
            continue
        if isinstance(value, str) and value:
            return True
    return False


def requires_client_certificates(config: zenoh.Config) -> bool:
    """Mutual TLS: does a TLS listener of ``config`` refuse clients without a certificate
    of its CA (``transport/link/tls/enable_mtls``)?"""
    try:
        return json.loads(config.get_json("transport/link/tls/enable_mtls")) is True
    except (zenoh.ZError, ValueError):
        return False


#: config keys whose values are files that zenoh reads when a session opens
NAMED_FILES = (
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/connect_certificate",
    "transport/link/tls/connect_private_key",
    "transport/auth/usrpwd/dictionary_file",
    "transport/auth/pubkey/public_key_file",
    "transport/auth/pubkey/private_key_file",
    "transport/auth/pubkey/known_keys_file",
)


def check_named_files(config: zenoh.Config, config_file: Path | None) -> None:
    """ConfigurationError naming the first certificate, key or credentials file of ``config``
    that cannot be read: zenoh says only 'Unable to connect' when a client's is missing."""
    for key in NAMED_FILES:
        try:
            value = json.loads(config.get_json(key))
        except (zenoh.ZError, ValueError):
            continue
        if not isinstance(value, str) or not value:
            continue
        path = Path(value)
        if path.is_file() and os.access(path, os.R_OK):
            continue
        where = f" in {config_file}" if config_file else ""
        start = "" if path.is_absolute() else f" (relative to the working directory {Path.cwd()})"
        raise ConfigurationError(f"cannot read {value}{start}, named by {key}{where}")
