"""The application layer: the ``bfc-coordinator`` command line and what it launches.

- ``entry_point``: the installed command, which says it is loading before the slow imports;
- ``commands``: the commands (start, resume, join, status); ``command_options``: the options
  ``start``, ``resume`` and ``join`` share, declared once;
- ``experiment_file`` and ``limits``: experiment files, ``--set`` and grids, and how many
  runs and which seeds an experiment may have; ``experiment_keys``: the file's keys and their
  types; ``experiment_grid``: the ``[grid]``'s lists and links; ``combinations``: values that
  must agree (an impossible one refused with its fix);
- ``launch_settings``: the options and the experiment file resolved into one
  ``LaunchSettings``; ``launch``: the first or a joined coordinator process, launched;
- ``preflight``: the checks before a launch (a damaged database, a port open to anyone);
- ``plan``: which runs to start, skip or continue; ``progress``: the progress display;
- ``status_command``: ``bfc-coordinator status``; ``provenance``: the software and machine an
  experiment ran on.

Nothing outside this package imports it (tests/commands/test_application_layer.py).
"""
