"""The run file: every tick's state, targets, commands, diagnostics and faults, for numpy alone.

A run file is an ``.npz`` with one array per field of ``core.sim.RECORD_LAYOUT`` (rows are
ticks), ``time_us`` (int64, the tick's time), ``ftc`` (the fault estimator's output of each
tick, ``core.ftc.FO_*`` slots), the run's ``metrics`` (``core.sim.MT_*``) and a
``metadata`` JSON string (controller, gains, faults, rates, code version). It is written
atomically: temp file, fsync, rename.

Must not import: ``firmware_sim.plant``.
"""

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from firmware_sim.core.arrays import FloatArray
from firmware_sim.core.ftc import FTC_OUTPUT_SIZE
from firmware_sim.core.sim import RECORD_SIZE, split_record

CHUNK_ROWS = 8192


class RunRecorder:
    """Collects record rows in preallocated chunks; rows are written in place by a kernel."""

    def __init__(self) -> None:
        self._chunks: list[FloatArray] = []
        self._times: list[np.ndarray[Any, np.dtype[np.int64]]] = []
        self._ftc: list[FloatArray] = []
        self._used = CHUNK_ROWS

    def next_row(self, time_us: int) -> FloatArray:
        """The (72,) row to fill for the tick at ``time_us``."""
        if self._used == CHUNK_ROWS:
            self._chunks.append(np.zeros((CHUNK_ROWS, RECORD_SIZE)))
            self._times.append(np.zeros(CHUNK_ROWS, dtype=np.int64))
            self._ftc.append(np.zeros((CHUNK_ROWS, FTC_OUTPUT_SIZE)))
            self._used = 0
        row: FloatArray = self._chunks[-1][self._used]
        self._times[-1][self._used] = time_us
        self._used += 1
        return row

    def ftc_row(self) -> FloatArray:
        """The (FTC_OUTPUT_SIZE,) row of the tick :meth:`next_row` last gave, to fill with
        the fault estimator's output."""
        row: FloatArray = self._ftc[-1][self._used - 1]
        return row

    @property
    def rows(self) -> int:
        """Ticks recorded so far."""
        return max(0, (len(self._chunks) - 1) * CHUNK_ROWS + self._used) if self._chunks else 0

    def records(self) -> FloatArray:
        """All rows so far, (ticks, 72)."""
        if not self._chunks:
            return np.zeros((0, RECORD_SIZE))
        return np.concatenate(self._chunks)[: self.rows]

    def times_us(self) -> np.ndarray[Any, np.dtype[np.int64]]:
        """Tick times so far, (ticks,) int64 µs."""
        if not self._times:
            return np.zeros(0, dtype=np.int64)
        return np.concatenate(self._times)[: self.rows]

    def save(self, path: Path, metrics: FloatArray, metadata: dict[str, Any]) -> None:
        """Write the run file atomically."""
        arrays: dict[str, Any] = dict(split_record(self.records()))
        arrays["time_us"] = self.times_us()
        ftc = np.concatenate(self._ftc) if self._ftc else np.zeros((0, FTC_OUTPUT_SIZE))
        arrays["ftc"] = ftc[: self.rows]
        arrays["metrics"] = metrics
        arrays["metadata"] = np.array(json.dumps(metadata, sort_keys=True))
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
        try:
            with os.fdopen(handle, "wb") as stream:
                np.savez(stream, **arrays)
                stream.flush()
                os.fsync(stream.fileno())
            os.replace(temporary, path)
        except BaseException:
            Path(temporary).unlink(missing_ok=True)
            raise
