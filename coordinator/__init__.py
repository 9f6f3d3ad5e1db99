"""The coordinator: owns every run's CEM state and critic tables, hands out rollout batches
over Zenoh, trains critics, evolves policies and writes results to SQLite."""
