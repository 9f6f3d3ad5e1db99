"""Stateless rollout workers: batch in, trajectories out (DESIGN 1). Never touch the database."""
