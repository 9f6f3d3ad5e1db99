"""The coordinator's service: the loop that serves runs to workers over Zenoh (DESIGN 2).

- ``loop``: :class:`Coordinator`, the one thread that owns runs, scheduler and store;
- ``events``: what other threads post to it, one frozen dataclass per kind;
- ``dispatch``: the worker-facing part (work queries, results, failures, liveliness);
- ``compute``: where computing happens (apply pool, split helpers, chaining);
- ``rollout_threads``: local workers as threads of this process;
- ``worker_processes``: local ``bfc-worker`` processes (``--worker-processes``);
- ``scheduler``: pure lease bookkeeping; ``transport``: Zenoh session set-up;
- ``options``: ServiceOptions and Progress.
"""
