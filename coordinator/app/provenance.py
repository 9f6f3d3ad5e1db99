"""The software and machine an experiment ran on, recorded with it (reproducibility)."""

from __future__ import annotations

import os
import platform
import socket
import sqlite3  # noqa: TID251 - only its library version is read
import sys
from importlib.metadata import PackageNotFoundError, version

#: distributions whose version can change a result or its speed
PACKAGES = ("numpy", "numba", "llvmlite", "eclipse-zenoh", "msgpack", "sqlite-utils")


def provenance_record() -> dict[str, object]:
    """Python, the key packages' versions, SQLite, and the machine (host, OS, CPU, cores)."""
    packages = {}
    for name in PACKAGES:
        try:
            packages[name] = version(name)
        except PackageNotFoundError:
            packages[name] = None
    return {
        "python": sys.version.split()[0],
        "python_implementation": platform.python_implementation(),
        "packages": packages,
        "sqlite": sqlite3.sqlite_version,
        "host": socket.gethostname(),
        "os": platform.platform(),
        "machine": platform.machine(),
        "processor": _cpu_model(),
        "cpu_count": os.cpu_count(),
    }


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"
