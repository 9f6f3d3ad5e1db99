"""``start`` and ``resume`` listening beyond this machine with neither TLS nor a password say
so in one warning line (coordinator/app/preflight.py): any host that reaches the port can join as
a worker or a member. The decision is tested in-process; the commands' wiring with the
session's opening stubbed, so that no public address is bound."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from bfc.common import zenoh_sessions
from bfc.common.endpoints import is_loopback
from bfc.common.errors import ConfigurationError
from bfc.coordinator.app.commands import app
from bfc.coordinator.app.preflight import listener_warning, open_listener_warning
from bfc.coordinator.store.results_store import open_database
from tests.support.processes import free_port

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


@pytest.mark.parametrize("endpoint, loopback", [
    ("tcp/127.0.0.1:7447", True), ("tcp/127.8.9.10:7447", True), ("tcp/[::1]:7447", True),
    ("tcp/localhost:7447", True), ("tcp/LocalHost:7447", True),
    ("tcp/[::ffff:127.0.0.1]:7447", True),
    ("tcp/0.0.0.0:7447", False), ("tcp/[::]:7447", False), ("tcp/10.0.0.5:7447", False),
    ("tcp/192.168.1.20:7447", False), ("udp/0.0.0.0:7447", False),
    ("tcp/coordinator.example.org:7447", False), ("tcp/128.0.0.1:7447", False),
])
def test_loopback_is_127_slash_8_the_ipv6_one_and_localhost(endpoint: str, loopback: bool
                                                            ) -> None:
    assert is_loopback(endpoint) is loopback


def test_the_warning_is_for_a_port_open_to_any_host_only() -> None:
    clear = open_listener_warning("tcp/0.0.0.0:7447", False, False, False)
    assert clear == ("warning: listening on tcp/0.0.0.0:7447 in clear (no TLS) and with no "
                     "password: any host that reaches this port can join as a worker or a "
                     "member; see deploy/README.md, section 5 for TLS and passwords")
    assert open_listener_warning("tcp/127.0.0.1:7447", False, False, False) is None
    assert open_listener_warning("tcp/0.0.0.0:7447", False, False, True) is None  # password
    assert open_listener_warning("tls/0.0.0.0:7447", True, True, False) is None  # mutual TLS
    unchecked = open_listener_warning("tls/0.0.0.0:7447", True, False, False)
    assert unchecked is not None and "neither mutual TLS nor a password" in unchecked


@pytest.mark.parametrize("listen, config_file, warns", [
    ("tcp/0.0.0.0:7447", None, True),
    ("tcp/0.0.0.0:7447", "coordinator.json5", True),
    ("tcp/0.0.0.0:7447", "coordinator-usrpwd.json5", False),
    ("tls/0.0.0.0:7447", "coordinator-mtls.json5", False),
    ("tls/0.0.0.0:7447", None, True),  # encrypted, but anyone may connect
    ("tcp/127.0.0.1:7447", "coordinator.json5", False),
])
def test_the_shipped_zenoh_configs_are_read_for_tls_and_passwords(
        listen: str, config_file: str | None, warns: bool) -> None:
    path = None if config_file is None else DEPLOY / config_file
    config = zenoh_sessions.session_config("peer", listen, path)
    assert (listener_warning(listen, config) is not None) is warns


@pytest.fixture()
def no_session(monkeypatch: pytest.MonkeyPatch) -> None:
    """Opening the Zenoh session fails at once: nothing is bound, nothing computed."""

    def refuse(config, listen):
        raise ConfigurationError(f"cannot listen on {listen}: stopped by the test")

    from bfc.coordinator.app import launch

    monkeypatch.setattr(launch, "open_session", refuse)


@pytest.mark.parametrize("command", ["start", "resume"])
@pytest.mark.parametrize("host, warns", [("0.0.0.0", True), ("127.0.0.1", False)])
def test_start_and_resume_say_it_in_one_line_before_listening(
        tmp_path: Path, no_session: None, command: str, host: str, warns: bool) -> None:
    db = tmp_path / "r.db"
    if command == "resume":
        open_database(db).close()  # a bfc database (resume needs one)
    listen = f"tcp/{host}:{free_port()}"
    options = ["--variant", "no_critic"] if command == "start" else []
    result = CliRunner().invoke(app, [command, "--db", str(db), "--listen", listen, "--quiet",
                                      *options])
    assert result.exit_code == 2, result.output
    lines = result.stderr.splitlines()
    assert lines[-1] == f"error: cannot listen on {listen}: stopped by the test"
    warnings = [line for line in lines if line.startswith("warning:")]
    assert len(warnings) == (1 if warns else 0) and len(lines) == 1 + len(warnings), lines
