"""What a peer can make a coordinator take (common/zenoh_sessions.py): messages over their key's cap
are refused on arrival while the coordinator goes on serving, and the admin space tells an
anonymous client nothing, whatever the configuration file says."""

from __future__ import annotations

import json
import signal
import sqlite3
from pathlib import Path

import pytest
import zenoh

from bfc.common import protocol, zenoh_sessions
from bfc.common import run_protocol as rp
from tests.support.processes import count, free_port, start_coordinator, wait_for

ARGUMENTS = ("--variant", "stepwise", "--generations", "6000", "--seed", "3",
             "--workers", "1")


def test_every_session_caps_messages_and_hides_its_admin_space(tmp_path: Path) -> None:
    generous = tmp_path / "zenoh.json5"
    generous.write_text(json.dumps({
        "adminspace": {"enabled": True, "permissions": {"read": True, "write": True}},
        "transport": {"link": {"rx": {"max_message_size": 2**34}},
                      "shared_memory": {"enabled": True}},
    }))
    for mode in ("peer", "client"):
        config = json.loads(str(zenoh_sessions.session_config(mode, "tcp/127.0.0.1:7447",
                                                         generous)))
        assert config["adminspace"]["enabled"] is False
        assert config["adminspace"]["permissions"] == {"read": False, "write": False}
        assert config["transport"]["link"]["rx"]["max_message_size"] \
            == zenoh_sessions.MAX_MESSAGE_BYTES
        assert config["transport"]["shared_memory"]["enabled"] is False
        limits = {key: rule["size_limit"] for rule in config["low_pass_filter"]
                  for key in rule["key_exprs"]}
        assert limits[protocol.key_result("*")] == zenoh_sessions.MAX_RESULT_BYTES
        assert limits[protocol.key_work("*", "*")] == zenoh_sessions.MAX_REQUEST_BYTES
        assert limits[rp.key_run_lease("*")] == zenoh_sessions.MAX_REQUEST_BYTES
        assert rp.key_run_rows("*") not in limits  # under the whole-message cap only


def test_the_caps_hold_the_largest_legitimate_messages() -> None:
    from tests.support.mutations import legitimate_sizes

    sizes = legitimate_sizes(generations=2)
    assert sizes["result, MAX_EPISODES_PER_BATCH"] < zenoh_sessions.MAX_RESULT_BYTES
    assert max(sizes["work request"], sizes["run lease request"]) < zenoh_sessions.MAX_REQUEST_BYTES
    one_run = max(size for name, size in sizes.items() if name.startswith("lease of one run"))
    assert 48 * one_run < zenoh_sessions.MAX_MESSAGE_BYTES  # a joined process's runs, by default


@pytest.mark.integration
@pytest.mark.slow
def test_oversize_queries_are_refused_and_the_coordinator_serves_on(tmp_path: Path) -> None:
    db, port = tmp_path / "results.db", free_port()
    process = start_coordinator(db, port, *ARGUMENTS, log=tmp_path / "coordinator.log")
    session = None
    try:
        assert wait_for(lambda: count(db, "select count(*) from generations") > 0, 120)
        session = zenoh.open(zenoh_sessions.session_config("client", f"tcp/127.0.0.1:{port}"))
        experiment = _experiment(session)

        def replies(key: str, payload: bytes | None) -> list[bytes | None]:
            return [reply.ok.payload.to_bytes() if reply.ok is not None else (
                reply.err.payload.to_bytes() if reply.err is not None else None)
                for reply in session.get(key, payload=payload, timeout=5.0)]

        # The admin space: nothing but the client's own session answers.
        own = f"@/{session.info.zid()}/"
        answered = [str(reply.ok.key_expr) for reply in session.get("@/**", timeout=2.0)
                    if reply.ok is not None]
        assert all(key.startswith(own) for key in answered), answered

        # On the key itself, Zenoh drops an oversize query on arrival: no reply, at once (a
        # query that waited for its 5 s timeout would end with Zenoh's "Timeout" error reply).
        oversize = b"x" * (zenoh_sessions.MAX_RESULT_BYTES + 2**20)
        assert replies(protocol.key_result(experiment), oversize) == []
        assert replies(protocol.key_work(experiment), b"x" * (100 * 2**10)) == []
        assert replies(rp.key_run_lease(experiment), b"x" * (100 * 2**10)) == []
        # On a wildcard, the filter does not apply: the coordinator refuses it itself.
        answers = replies(f"bfc/{experiment}/**", oversize)
        reasons = sorted(protocol.unpack(answer, experiment).get("reason", "?")[:8]
                         for answer in answers if answer is not None)
        assert reasons.count("oversize") == 4, reasons  # work, result, status, run lease
        # Serving on: status answers, generations keep coming.
        status = replies(protocol.key_status(experiment), None)
        assert protocol.unpack(status[0], experiment)["type"] == "status"
        done = count(db, "select count(*) from generations")
        assert wait_for(lambda: count(db, "select count(*) from generations") > done, 30)
        assert process.poll() is None
    finally:
        if session is not None:
            session.close()
        process.send_signal(signal.SIGINT)
        process.wait(60)
    with sqlite3.connect(db) as connection:
        kinds = [json.loads(detail)["kind"] for (detail,) in connection.execute(
            "select detail from events where kind = 'rejected_messages'")]
    assert "oversize" in kinds


def _experiment(session: zenoh.Session) -> str:
    for reply in session.liveliness().get(protocol.COORDINATOR_DISCOVERY_KEY, timeout=2.0):
        if reply.ok is not None:
            return protocol.experiment_from_coordinator_key(str(reply.ok.key_expr))
    raise AssertionError("no coordinator token")
