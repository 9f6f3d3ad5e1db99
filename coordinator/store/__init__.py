"""Storage: every line of SQL in bfc is in this package (DESIGN 4).

- ``results_store``: :class:`ResultsStore`, the coordinator's one writer (schema, migrations,
  buffered rows, one transaction per flush);
- ``checkpoint``: a run's state as bytes and back (Run.state / Run.from_state);
- ``resume``: unfinished runs back from their checkpoints;
- ``queries``: the read-only reader behind ``bfc-results``.
"""
