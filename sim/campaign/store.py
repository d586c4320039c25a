"""The results store: one JSON Lines file, one record per run, appended and flushed to disk as each run ends.

The first line is a header ({"campaign", "fingerprint", "runs"}); the store refuses to resume under another
fingerprint (other base configuration, mission, faults or times: the records would be of other flights). A record
is keyed by its ``run_id`` (parameters and seed); a record already held is never written again, so a campaign
resumed after Ctrl-C, a lost worker or a reboot skips the runs done and loses none. A last line cut short by a
crash mid-write is counted and dropped on reading (its run flies again). `write_parquet` exports the records as
one flat table (columns ``param.KEY``, ``metric.NAME``, ``timing.NAME``) when pyarrow is installed.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

RESULTS_NAME = "results.jsonl"


class StoreError(Exception):
    """A results store that cannot be used for this campaign (one line)."""


def _clean(value: Any) -> Any:
    """NaN and infinities as None (JSON has neither)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


class ResultStore:
    """The records of one campaign in DIR/results.jsonl."""

    def __init__(self, directory: str | Path, campaign: str, fingerprint: str, fresh: bool = False):
        self.dir = Path(directory)
        self.path = self.dir / RESULTS_NAME
        self.records: dict[str, dict[str, Any]] = {}
        self.torn = 0  # lines dropped on reading (cut short by a crash mid-write)
        self.dir.mkdir(parents=True, exist_ok=True)
        if fresh and self.path.exists():
            self.path.unlink()
        if self.path.exists() and self.path.stat().st_size:
            self._read(fingerprint)
            self._repair()
        else:
            with open(self.path, "w", encoding="utf-8") as f:
                f.write(json.dumps({"campaign": campaign, "fingerprint": fingerprint}) + "\n")
                f.flush()
                os.fsync(f.fileno())
        self._file = open(self.path, "a", encoding="utf-8")

    def _read(self, fingerprint: str) -> None:
        lines = self.path.read_text(encoding="utf-8").splitlines()
        try:
            header = json.loads(lines[0])
        except (ValueError, IndexError, RecursionError):
            header = None
        if not isinstance(header, dict) or "fingerprint" not in header:
            raise StoreError(f"{self.path}: not a campaign results file (no header line); use another --out")
        if header["fingerprint"] != fingerprint:
            raise StoreError(f"{self.path}: written by another campaign (base configuration, mission, faults or "
                             "times differ); use another --out, or --fresh to start over")
        for line in lines[1:]:
            try:
                rec = json.loads(line)
                self.records.setdefault(rec["run_id"], rec)
            except (ValueError, KeyError, TypeError, RecursionError):
                self.torn += 1

    def _repair(self) -> None:
        """Rewrite the file without torn lines (atomically), so the next append starts on a line of its own."""
        if not self.torn and self.path.read_bytes().endswith(b"\n"):
            return
        head = self.path.read_text(encoding="utf-8").splitlines()[0]
        tmp = self.path.with_suffix(".tmp")
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(head + "\n")
            for rec in self.records.values():
                f.write(json.dumps(rec) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)

    def __contains__(self, run_id: str) -> bool:
        return run_id in self.records

    def add(self, record: dict[str, Any]) -> bool:
        """Append the record (on disk before this returns); False if the run was held already."""
        if record["run_id"] in self.records:
            return False
        record = _clean(record)
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())
        self.records[record["run_id"]] = record
        return True

    def close(self) -> None:
        self._file.close()


def flat(record: dict[str, Any]) -> dict[str, Any]:
    """One record as one flat row (param., metric., timing. prefixes)."""
    row = {"run_id": record["run_id"], "cell_id": record["cell_id"], "seed": record["seed"],
           "error": record.get("error")}
    row.update({f"param.{k}": v for k, v in record["params"].items()})
    row.update({f"metric.{k}": v for k, v in record["metrics"].items()})
    row.update({f"timing.{k}": v for k, v in record.get("timing", {}).items()})
    return row


def write_parquet(records: list[dict[str, Any]], path: str | Path) -> Path:
    """The records as a Parquet table (needs pyarrow: the cluster extra). Lists become JSON text."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = [flat(r) for r in records]
    columns = list(dict.fromkeys(k for row in rows for k in row))
    data = {}
    for c in columns:
        values = [row.get(c) for row in rows]
        if any(isinstance(v, (list, dict)) for v in values):
            values = [None if v is None else json.dumps(v) for v in values]
        elif len({type(v) for v in values if v is not None} - {bool}) > 1:  # int beside float: all float
            values = [None if v is None else (v if isinstance(v, bool) else float(v)) for v in values]
        data[c] = values
    pq.write_table(pa.table(data), str(path))
    return Path(path)
