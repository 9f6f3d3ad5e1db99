"""Storage of EEFCLT ensemble tables as dense arrays, and their checkpoint form (method §4.3).

:class:`EnsembleTables` packs the ensembles of C critics over K keys into two arrays, an
aggregate (V, W, M, g_last) per key and a sub-entry (v_j, w_j, mu_j) per key and step, so that
one update touches two cache lines instead of seven and a numba function takes two array
arguments instead of seven (every array argument of a numba call costs reference-count
traffic). The maths that updates them is coordinator/critics/ensemble.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bfc.common.constants import N_STEPS

# Field indices of EnsembleTables.aggregate[c, x, :] and EnsembleTables.subs[c, x, j, :].
VALUE, WEIGHT, LOG_DECAY, LAST_GENERATION = 0, 1, 2, 3
SUB_VALUE, SUB_WEIGHT, SUB_LOG_DECAY = 0, 1, 2
N_AGGREGATE_FIELDS = 4
N_SUB_FIELDS = 3

#: Names of the arrays of :meth:`EnsembleTables.to_state`.
TABLE_FIELDS: tuple[str, ...] = (
    "value",
    "weight",
    "log_decay",
    "last_generation",
    "sub_value",
    "sub_weight",
    "sub_log_decay",
)


@dataclass(frozen=True)
class EnsembleTables:
    """The EEFCLT ensembles of C critics over K keys with T = 100 sub-critics each.

    aggregate: float64[C, K, 4], per key (V, W, M, g_last):
        V the value C_Ens(x); W = sum_j w_j as of the key's last update; M the log of the
        product of every decay factor of the key so far; g_last the generation of the last
        update (an integer, exact in float64).
    subs: float64[C, K, T, 3], per sub-critic (v_j, w_j, mu_j): w_j is caught up to M = mu_j.

    The kernels update the arrays in place; the dataclass only fixes which arrays.
    """

    aggregate: np.ndarray
    subs: np.ndarray

    @classmethod
    def zeros(cls, n_critics: int, n_keys: int, n_subs: int = N_STEPS) -> EnsembleTables:
        """Fresh tables, every entry 0 (method §4)."""
        return cls(
            aggregate=np.zeros((n_critics, n_keys, N_AGGREGATE_FIELDS)),
            subs=np.zeros((n_critics, n_keys, n_subs, N_SUB_FIELDS)),
        )

    @classmethod
    def zeros_interleaved(
        cls, count: int, n_critics: int, n_keys: int, n_subs: int = N_STEPS
    ) -> list[EnsembleTables]:
        """``count`` fresh tables over the same keys whose entries for one (critic, key, j) are
        adjacent in memory (strided views of one allocation).

        For ensembles that are always updated at the same (key, j) one after the other, such as
        a Q ensemble and the combined ensemble fed from it: the second update finds its cache
        lines already loaded by the first.
        """
        aggregate = np.zeros((n_critics, n_keys, count, N_AGGREGATE_FIELDS))
        subs = np.zeros((n_critics, n_keys, n_subs, count, N_SUB_FIELDS))
        return [cls(aggregate=aggregate[:, :, i], subs=subs[:, :, :, i]) for i in range(count)]

    @property
    def value(self) -> np.ndarray:
        """V: float64[C, K] (a view)."""
        return self.aggregate[:, :, VALUE]

    @property
    def weight(self) -> np.ndarray:
        """W: float64[C, K] (a view)."""
        return self.aggregate[:, :, WEIGHT]

    @property
    def sub_value(self) -> np.ndarray:
        """v_j: float64[C, K, T] (a view)."""
        return self.subs[:, :, :, SUB_VALUE]

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(aggregate, subs), the order the kernels take them in."""
        return self.aggregate, self.subs

    def last_generation(self) -> int:
        """The latest g_last of any key (0 for fresh tables)."""
        return int(self.aggregate[:, :, LAST_GENERATION].max(initial=0.0))

    def caught_up_sub_weights(self) -> np.ndarray:
        """Every w_j decayed to its key's last update: float64[C, K, T] (a new array)."""
        behind = self.aggregate[:, :, None, LOG_DECAY] - self.subs[:, :, :, SUB_LOG_DECAY]
        return self.subs[:, :, :, SUB_WEIGHT] * np.exp(behind)

    def to_state(self, prefix: str) -> dict[str, np.ndarray]:
        """Copies of the tables as named arrays ``prefix.field`` (TABLE_FIELDS).

        value, weight, log_decay: float64[C, K]; last_generation: int64[C, K];
        sub_value, sub_weight, sub_log_decay: float64[C, K, T].
        """
        aggregate = {
            "value": self.aggregate[:, :, VALUE].copy(),
            "weight": self.aggregate[:, :, WEIGHT].copy(),
            "log_decay": self.aggregate[:, :, LOG_DECAY].copy(),
            "last_generation": self.aggregate[:, :, LAST_GENERATION].astype(np.int64),
            "sub_value": self.subs[:, :, :, SUB_VALUE].copy(),
            "sub_weight": self.subs[:, :, :, SUB_WEIGHT].copy(),
            "sub_log_decay": self.subs[:, :, :, SUB_LOG_DECAY].copy(),
        }
        return {f"{prefix}.{name}": aggregate[name] for name in TABLE_FIELDS}

    def load_state(self, prefix: str, state: dict[str, np.ndarray]) -> None:
        """Overwrite the tables with what :meth:`to_state` returned (shapes/dtypes checked)."""
        aggregate_shape = self.aggregate.shape[:2]
        sub_shape = self.subs.shape[:3]
        destinations = (
            (self.aggregate, VALUE, aggregate_shape, np.float64),
            (self.aggregate, WEIGHT, aggregate_shape, np.float64),
            (self.aggregate, LOG_DECAY, aggregate_shape, np.float64),
            (self.aggregate, LAST_GENERATION, aggregate_shape, np.int64),
            (self.subs, SUB_VALUE, sub_shape, np.float64),
            (self.subs, SUB_WEIGHT, sub_shape, np.float64),
            (self.subs, SUB_LOG_DECAY, sub_shape, np.float64),
        )
        sources = []
        for name, (_, _, shape, dtype) in zip(TABLE_FIELDS, destinations, strict=True):
            source = np.asarray(state[f"{prefix}.{name}"])
            if source.shape != shape or source.dtype != dtype:
                raise ValueError(
                    f"state {prefix}.{name}: expected {np.dtype(dtype)}{list(shape)}, "
                    f"got {source.dtype}{list(source.shape)}"
                )
            sources.append(source)
        # Validate everything before writing anything, so a bad state leaves the tables intact.
        for source, (array, field, _, _) in zip(sources, destinations, strict=True):
            array[..., field] = source
