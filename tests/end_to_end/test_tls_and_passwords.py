"""The TLS and password configs of deploy/, as shipped: real coordinator and worker processes
over Zenoh on loopback, certificates made by deploy/make-certificates.sh, real SQLite.

Each process runs in a folder that holds what its config names (``tls/...``,
``credentials.txt``), as it would on its own machine. A refused worker is given
``--idle-exit 0.5``, so that its refusal ends in a bounded time with exit code 2 (after a
first try and two more, 0.2 s and 0.4 s later)."""

from __future__ import annotations

import contextlib
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import zenoh

from bfc.common.errors import ConfigurationError
from bfc.coordinator.service.worker_processes import LocalWorkers
from bfc.coordinator.service.zenoh_edge import coordinator_config, open_session
from bfc.workers.zenoh_edge import worker_config
from tests.support.processes import (
    count,
    environment,
    free_port,
    generation_rows,
    start_in_process,
)

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
SHORT_RUN = ("--variant", "bidi_ens_td_lambda", "--generations", "3",
             "--evaluation-episodes", "2")
REFUSED_WITHIN = 60.0  # seconds for a refused worker to warm up, retry and give up

needs_openssl = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")


def make_certificates(folder: Path, *steps: tuple[str, ...]) -> None:
    for step in steps:
        subprocess.run(["bash", str(DEPLOY / "make-certificates.sh"), step[0], str(folder),
                        *step[1:]], check=True, capture_output=True, timeout=60)


@pytest.fixture(scope="module")
def machines(tmp_path_factory: pytest.TempPathFactory) -> SimpleNamespace:
    """Working folders: the coordinator's and a worker's (one CA), an intruder's (a client
    certificate of a foreign CA), and a bare one (the CA, no certificate of its own)."""
    root = tmp_path_factory.mktemp("machines")
    home, foreign = root / "home", root / "foreign"
    make_certificates(home / "tls", ("ca",), ("coordinator", "localhost"), ("worker",))
    make_certificates(foreign / "tls", ("ca",), ("worker",))
    intruder, bare = root / "intruder", root / "bare"
    (intruder / "tls").mkdir(parents=True)
    (bare / "tls").mkdir(parents=True)
    for folder in (intruder, bare):  # both trust the right CA: the coordinator is genuine
        shutil.copy(home / "tls" / "ca.pem", folder / "tls" / "ca.pem")
    for name in ("worker.pem", "worker-key.pem"):
        shutil.copy(foreign / "tls" / name, intruder / "tls" / name)
    bare_config = bare / "server-only-tls.json5"
    bare_config.write_text(json.dumps({
        "mode": "client",
        "transport": {"link": {"tls": {"root_ca_certificate": "tls/ca.pem"}}},
    }))
    return SimpleNamespace(home=home, intruder=intruder, bare=bare, bare_config=bare_config)


@pytest.fixture(scope="module")
def plain_rows(tmp_path_factory: pytest.TempPathFactory) -> list[tuple]:
    """The short run's rows without TLS or passwords, the reference (in this process, rolled
    out by a local thread: a reference is not about processes)."""
    db = tmp_path_factory.mktemp("plain") / "plain.db"
    code, stderr = start_in_process(db, *SHORT_RUN, "--workers", "1")
    assert code == 0, stderr
    rows = generation_rows(db)
    assert len(rows) == 3
    return rows


def start(command: list[str], cwd: Path, log: Path) -> subprocess.Popen:
    return subprocess.Popen(command, cwd=cwd, stdout=open(log, "wb"), stderr=subprocess.STDOUT,
                            env=environment(), stdin=subprocess.DEVNULL)


def coordinator(db: Path, listen: str, config: str, cwd: Path, *arguments: str
                ) -> subprocess.Popen:
    command = [sys.executable, "-m", "bfc.coordinator.app", "start", "--db", str(db),
               "--listen", listen, "--zenoh-config", str(DEPLOY / config), "--quiet",
               *SHORT_RUN, *arguments]
    return start(command, cwd, db.with_suffix(".log"))


def worker(connect: str, config: Path | None, cwd: Path, log: Path, *arguments: str
           ) -> subprocess.Popen:
    command = [sys.executable, "-m", "bfc.workers.cli", "--connect", connect, "--quiet",
               *arguments]
    if config is not None:
        command += ["--zenoh-config", str(config)]
    return start(command, cwd, log)


def status(connect: str, config: Path | None, cwd: Path) -> subprocess.CompletedProcess:
    """``bfc-coordinator status --json`` with ``config``, run in this process in the folder
    ``cwd`` (a client like the workers; its process is not what these tests are about)."""
    from typer.testing import CliRunner

    from bfc.coordinator.app.commands import app

    command = ["status", "--connect", connect, "--json"] + (
        [] if config is None else ["--zenoh-config", str(config)])
    with contextlib.chdir(cwd):
        result = CliRunner().invoke(app, command)
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return subprocess.CompletedProcess(command, result.exit_code, result.stdout, result.stderr)


def wait_until_serving(process: subprocess.Popen, connect: str, config: Path, cwd: Path,
                       timeout: float = 120.0) -> dict:
    """The coordinator's status, asked with ``config`` until it answers."""
    until = time.monotonic() + timeout
    while time.monotonic() < until and process.poll() is None:
        answer = status(connect, config, cwd)
        if answer.returncode == 0:
            return json.loads(answer.stdout)[0]
        time.sleep(0.3)
    raise AssertionError(f"no status from the coordinator at {connect}")


def refused_workers(attempts: dict[str, tuple[str, Path | None, Path]], tmp_path: Path
                    ) -> dict[str, tuple[subprocess.Popen, str, Path]]:
    """Workers that should be refused: name -> (endpoint, config, working folder)."""
    started = {}
    for name, (endpoint, config, cwd) in attempts.items():
        log = tmp_path / f"{name}.log"
        started[name] = (worker(endpoint, config, cwd, log, "--idle-exit", "0.5"), endpoint, log)
    return started


def assert_refused(workers: dict[str, tuple[subprocess.Popen, str, Path]]) -> None:
    """Each worker gave up (exit code 2) saying it could not connect."""
    for name, (process, endpoint, log) in workers.items():
        code = process.wait(REFUSED_WITHIN)
        text = log.read_text()
        assert code == 2, f"{name} worker: exit code {code}\n{text}"
        assert f"cannot connect to {endpoint}" in text, f"{name} worker:\n{text}"
        assert ".rs:" not in text  # no Rust source locations for the user


def finish(coordinator_process: subprocess.Popen, good_worker: subprocess.Popen) -> None:
    assert coordinator_process.wait(120) == 0
    assert good_worker.wait(30) == 0  # told to stop when the run was done


def stop(*processes: subprocess.Popen) -> None:
    for process in processes:
        if process.poll() is None:
            process.kill()
            process.wait()


@pytest.mark.integration
@pytest.mark.slow
@needs_openssl
def test_mutual_tls_admits_only_workers_with_a_certificate_of_its_ca(
        machines: SimpleNamespace, plain_rows: list[tuple], tmp_path: Path) -> None:
    home, port = machines.home, free_port()
    connect = f"tls/127.0.0.1:{port}"
    db = tmp_path / "mtls.db"
    served = coordinator(db, connect, "coordinator-mtls.json5", home, "--workers", "0")
    processes = [served]
    try:
        worker_file = DEPLOY / "worker-mtls.json5"
        assert wait_until_serving(served, connect, worker_file, home)["generations"] == 3
        refused = refused_workers({
            "plain-tcp": (f"tcp/127.0.0.1:{port}", None, tmp_path),
            "certificate-less": (connect, machines.bare_config, machines.bare),
            "foreign-CA": (connect, worker_file, machines.intruder),
        }, tmp_path)
        processes += [process for process, _, _ in refused.values()]
        assert status(connect, machines.bare_config, machines.bare).returncode == 2
        assert_refused(refused)
        answer = wait_until_serving(served, connect, worker_file, home)
        assert answer["generations_done"] == 0 and answer["workers"] == 0
        assert count(db, "select count(*) from events where kind = 'worker_joined'") == 0

        good = worker(connect, worker_file, home, tmp_path / "worker.log")
        processes.append(good)
        finish(served, good)
    finally:
        stop(*processes)
    assert generation_rows(db) == plain_rows


@pytest.mark.integration
@pytest.mark.slow
def test_user_and_password_admit_only_listed_clients(
        plain_rows: list[tuple], tmp_path: Path) -> None:
    credentials = []
    for name in ("coordinator-usrpwd.json5", "worker-usrpwd.json5"):
        config = zenoh.Config.from_file(str(DEPLOY / name))
        user, password = (json.loads(config.get_json(f"transport/auth/usrpwd/{key}"))
                          for key in ("user", "password"))
        credentials.append(f"{user}:{password}\n")
    (tmp_path / "credentials.txt").write_text("".join(credentials))
    wrong = tmp_path / "wrong-password.json5"
    wrong.write_text(json.dumps({"mode": "client", "transport": {"auth": {"usrpwd": {
        "user": "worker", "password": "not-the-password"}}}}))

    connect = f"tcp/127.0.0.1:{free_port()}"
    db = tmp_path / "usrpwd.db"
    served = coordinator(db, connect, "coordinator-usrpwd.json5", tmp_path, "--workers", "0")
    processes = [served]
    try:
        worker_file = DEPLOY / "worker-usrpwd.json5"
        wait_until_serving(served, connect, worker_file, tmp_path)
        refused = refused_workers({"wrong-password": (connect, wrong, tmp_path),
                                   "anonymous": (connect, None, tmp_path)}, tmp_path)
        processes += [process for process, _, _ in refused.values()]
        assert status(connect, wrong, tmp_path).returncode == 2
        assert_refused(refused)
        assert count(db, "select count(*) from generations") == 0

        good = worker(connect, worker_file, tmp_path, tmp_path / "worker.log")
        processes.append(good)
        finish(served, good)
    finally:
        stop(*processes)
    assert generation_rows(db) == plain_rows


@pytest.mark.integration
@pytest.mark.slow
@needs_openssl
def test_worker_processes_get_the_coordinators_tls_config(
        machines: SimpleNamespace, plain_rows: list[tuple], tmp_path: Path) -> None:
    db = tmp_path / "local.db"
    served = coordinator(db, f"tls/127.0.0.1:{free_port()}", "coordinator-mtls.json5",
                         machines.home, "--workers", "0", "--worker-processes", "1")
    try:
        assert served.wait(120) == 0, db.with_suffix(".log").read_text()
    finally:
        stop(served)
    assert generation_rows(db) == plain_rows


def test_a_missing_certificate_is_named_in_one_line(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # no tls/ folder here
    with pytest.raises(ConfigurationError) as worker_error:
        worker_config("tls/127.0.0.1:7447", DEPLOY / "worker-mtls.json5")
    with pytest.raises(ConfigurationError) as coordinator_error:
        coordinator_config("tls/127.0.0.1:7447", DEPLOY / "coordinator-mtls.json5")
    for error, name in ((worker_error, "worker-mtls.json5"),
                        (coordinator_error, "coordinator-mtls.json5")):
        text = str(error.value)
        assert "cannot read tls/ca.pem" in text and name in text and "\n" not in text
        assert "root_ca_certificate" in text


def test_local_worker_processes_are_given_the_zenoh_config(tmp_path: Path) -> None:
    config = tmp_path / "coordinator.json5"
    command = LocalWorkers(1, "tls/127.0.0.1:7447", "e1", config).command()
    assert command[-2:] == ["--zenoh-config", str(config)]
    assert "--zenoh-config" not in LocalWorkers(1, "tcp/127.0.0.1:7447", "e1").command()


@pytest.mark.integration  # its certificates are made by deploy/make-certificates.sh (openssl)
@pytest.mark.slow
@needs_openssl
def test_the_mutual_tls_coordinator_refuses_to_listen_in_clear(
        machines: SimpleNamespace, monkeypatch) -> None:
    monkeypatch.chdir(machines.home)
    listen = f"tcp/127.0.0.1:{free_port()}"
    with pytest.raises(ConfigurationError, match="Unsupported protocol: tcp"):
        open_session(coordinator_config(listen, DEPLOY / "coordinator-mtls.json5"), listen)


def test_no_coordinator_config_names_listen_endpoints() -> None:
    """--listen gives them; and the processes that `start` starts itself read the file as
    clients, which would try to listen on them too, and fail on the coordinator's port."""
    default = zenoh.Config().get_json("listen/endpoints")
    for path in sorted(DEPLOY.glob("coordinator*.json5")):
        assert zenoh.Config.from_file(str(path)).get_json("listen/endpoints") == default, path
