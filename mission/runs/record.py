"""Per-tick records (CSV) that cost next to nothing on the tick.

A CSV row of 24 floats costs about 11 us to format, too much for a loop
that has 200 us a step. A :class:`CsvRecord` appends each row to a C double
array (about 0.3 us). Every ``spool_rows`` rows it moves the block to a raw
``PATH.part`` file in one C call (array.tofile, about 100 us per 2,000
rows), so a process that is killed still leaves its data on disk. At close
it writes the CSV and removes the spool. The header is the column names;
values are floats, written with 9 significant digits.
"""

from __future__ import annotations

import csv
import os
import time
from array import array
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType


class CsvRecord:
    def __init__(self, path: str | Path, columns: Sequence[str], spool_rows: int = 2000) -> None:
        self.path = Path(path)
        self.columns = tuple(columns)
        self.spool_path = self.path.with_name(self.path.name + ".part")
        self._n = len(self.columns)
        self._buf = array("d")
        self._spool_at = spool_rows * self._n
        self._spool = self.spool_path.open("wb")
        self.rows = 0
        self._closed = False

    def write(self, row: Sequence[float]) -> None:
        """Append one row (len == number of columns)."""
        self._buf.extend(row)
        self.rows += 1
        if len(self._buf) >= self._spool_at:
            self._buf.tofile(self._spool)
            self._buf = array("d")

    def close(self) -> None:
        """Write the CSV and remove the spool."""
        if self._closed:
            return
        self._closed = True
        self._buf.tofile(self._spool)
        self._spool.close()
        data = array("d")
        with self.spool_path.open("rb") as fh:
            data.frombytes(fh.read())
        n = self._n
        with self.path.open("w", newline="") as out:
            w = csv.writer(out)
            w.writerow(self.columns)
            for i in range(0, len(data), n):
                w.writerow([f"{v:.9g}" for v in data[i : i + n]])
        os.unlink(self.spool_path)

    def __enter__(self) -> CsvRecord:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def new_run_folder(root: Path, name: str) -> Path:
    """asv-runs/<time>-<mission>[-N]: created here and now, so two runs started in one second never share one."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for n in range(1, 1000):
        folder = root / (f"{stamp}-{name}" if n == 1 else f"{stamp}-{name}-{n}")
        try:
            folder.mkdir(parents=True, exist_ok=False)
            return folder
        except FileExistsError:
            continue
    raise OSError(f"no free run folder name under {root} for {stamp}-{name}")
