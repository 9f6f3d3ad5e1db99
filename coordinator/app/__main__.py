"""``python -m bfc.coordinator.app``: ``bfc-coordinator`` without its installed script (the
joined processes of ``start --procs`` are started so, and the tests)."""

from bfc.coordinator.app.commands import main

if __name__ == "__main__":
    main()
