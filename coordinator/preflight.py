"""What ``bfc-coordinator start`` and ``resume`` check before they write: that an existing
database file is sound (store/health.py).
"""

from __future__ import annotations

from pathlib import Path

import typer


def check_database(db: Path, quiet: bool) -> None:
    """StorageError unless the existing file ``db`` is sound (SQLite's quick_check); a new
    or empty file passes. Says so first when the check will take a while (a large file)."""
    from bfc.coordinator.store import health

    if not quiet and db.is_file() and db.stat().st_size > health.ANNOUNCED_BYTES:
        typer.echo(f"checking {db} ({db.stat().st_size / 2**30:.1f} GiB) with SQLite's "
                   "quick_check...", err=True)
    health.check_file(db)
