"""What the coordinator reads of the runs table: the queue of runs, labels, progress.

:class:`RunQueue` is what the service and the commands read to choose runs: which runs
of a configuration exist, which are unfinished or failed, their experiment, variants, labels,
planned and stored generations. The queries of many runs read the table once, not once per
run. Reads need no lock: they work while another process holds the write lock (WAL).
"""

from __future__ import annotations

import json
from typing import Any

from bfc.common.errors import BfcError
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.store.run_config import config_from_json


class RunQueue:
    """Reads of ``self.db``'s runs for the service and the commands."""

    db: Any

    def runs_like(self, config: RunConfig) -> list[tuple[int, str]]:
        """(run id, status) of every stored run of exactly ``config`` (any experiment), by id;
        legacy configs (sensing stored as a code) match too."""
        rows = self.db.query(
            "select id, status, config from runs where variant = ? and seed = ? order by id",
            [config.variant, config.seed],
        )
        found = []
        for row in rows:
            try:
                same = config_from_json(row["config"]) == config
            except (TypeError, ValueError, BfcError):
                same = False
            if same:
                found.append((int(row["id"]), row["status"]))
        return found

    def unfinished_run_ids(self) -> list[int]:
        """Every run whose status is running or interrupted, by id."""
        return [int(row["id"]) for row in self.db.query(
            "select id from runs where status in ('running', 'interrupted') order by id")]

    def unfinished_ids(self, run_ids: list[int]) -> list[int]:
        """Those of ``run_ids`` that are neither completed nor failed."""
        wanted = set(run_ids)
        return [run_id for run_id in self.unfinished_run_ids() if run_id in wanted]

    def experiment_of(self, run_id: int) -> str | None:
        row = next(self.db.query("select experiment_id from runs where id = ?", [run_id]), None)
        return None if row is None else row["experiment_id"]

    def variants_of(self, run_ids: list[int]) -> list[str]:
        wanted = set(run_ids)
        return list(dict.fromkeys(row["variant"] for row in self.db.query(
            "select id, variant from runs order by id") if row["id"] in wanted))

    def domains_of(self, run_ids: list[int]) -> list:
        """The distinct domains (DomainParameters) of the runs, in id order."""
        wanted = set(run_ids)
        domains = {}
        for row in self.db.query("select id, config from runs order by id"):
            if row["id"] in wanted:
                try:
                    domains[config_from_json(row["config"]).parameters.domain] = None
                except (TypeError, ValueError, BfcError):
                    continue  # such a run fails, with its reason, when it is restored
        return list(domains)

    def arm_count(self, run_ids: list[int]) -> int:
        """How many arms the runs form: distinct configurations once the seed is set aside
        (one variant at one setting of every parameter is one arm)."""
        wanted = set(run_ids)
        arms = set()
        for row in self.db.query("select id, config from runs order by id"):
            if row["id"] in wanted:
                try:
                    config = json.loads(row["config"])
                except (TypeError, ValueError):
                    config = row["config"]
                if isinstance(config, dict):
                    config.pop("seed", None)
                arms.add(json.dumps(config, sort_keys=True))
        return len(arms)

    def failed_run_ids(self) -> list[int]:
        """Every run whose status is failed, by id (``resume --retry-failed`` revives them)."""
        return [int(row["id"]) for row in self.db.query(
            "select id from runs where status = 'failed' order by id")]

    def failed_ids(self, run_ids: list[int]) -> list[int]:
        wanted = set(run_ids)
        return [run_id for run_id in self.failed_run_ids() if run_id in wanted]

    def run_labels(self, run_ids: list[int]) -> dict[int, tuple[str, int]]:
        """run id -> (variant, seed)."""
        wanted = set(run_ids)
        return {int(row["id"]): (row["variant"], int(row["seed"])) for row in self.db.query(
            "select id, variant, seed from runs order by id") if row["id"] in wanted}

    def planned_generations(self, run_ids: list[int]) -> dict[int, int]:
        wanted = set(run_ids)
        return {int(row["id"]): int(row["generations"]) for row in self.db.query(
            "select id, generations from runs") if row["id"] in wanted}

    def generations_done(self, run_ids: list[int]) -> dict[int, int]:
        """run id -> its generations stored so far (what a progress display starts from);
        one grouped query, whatever the number of runs."""
        stored = {int(row["run_id"]): int(row["n"]) for row in self.db.query(
            "select run_id, count(*) as n from generations group by run_id")}
        return {run_id: stored.get(run_id, 0) for run_id in run_ids}
