"""Storage: every line of SQL in bfc is in this package (docs/design.md §4).

- ``results_store``: :class:`ResultsStore`, the coordinator's one writer (buffered rows, one
  transaction per flush), the local sink; ``write_buffer``: what it holds between flushes;
- ``schema``: the schema, its migrations and how a file is opened; ``health``: SQLite's
  quick_check before a coordinator writes, and one line for a damaged file;
- ``write_retry``: BEGIN IMMEDIATE transactions, retries with backoff, the pause while the
  database is locked or full; ``unsaved``: the rows kept beside a database that stayed so;
- ``writer_claim``: one live coordinator per database;
- ``redone_rows``: generations computed again are checked against the stored rows;
- ``checkpoint``: a run's state as bytes and back (Run.state / Run.from_state);
- ``resume``: unfinished runs back from their checkpoints;
- ``reads``: every read of the tables, in one reader (the writer's reads and the read-only
  reader behind ``bfc-results``);
- ``sink``: the sink contract the store and a joined process's RemoteStore implement.
"""
