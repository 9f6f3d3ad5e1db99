"""Stateless rollout workers: batch in, trajectories out (docs/design.md §1.3). Never touch the
database."""
