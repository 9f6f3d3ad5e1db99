"""The coordinator's service: the loop that serves runs to workers over Zenoh (docs/design.md §1.5).

- ``loop``: :class:`Coordinator`, the one thread that owns runs, scheduler and store;
- ``events``: what other threads post to it, one frozen dataclass per kind;
- ``dispatch``: the worker-facing part (work queries, results, failures, liveliness, lease
  tokens);
- ``verification``: which remote results are checked, quarantine, and the snapshots that
  runs are rewound to;
- ``compute``: where computing happens (apply pool, split helpers, chaining);
- ``rollout_threads``: local workers as threads of this process;
- ``worker_processes``: local ``bfc-worker`` processes (``--worker-processes``);
- ``scheduler``: pure assignment bookkeeping (which worker holds which batch);
- ``settings``: ServiceSettings; ``status``: ProgressSnapshot and the ``status`` answer;
- ``zenoh_edge``, ``member_zenoh_edge``: the only modules here that import Zenoh;
- ``run_leases``, ``run_lending``, ``member``: runs shared among coordinator processes
  (docs/design.md §6).
"""
