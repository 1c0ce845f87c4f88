"""Run logs: ``iterations.csv`` (tidy, one row per trial x iteration) and ``log.mcap``.

Both files are flushed after every iteration, so a run killed at any moment keeps every finished
iteration readable:

- the CSV is plain text; a killed run may end in a partial last line (no trailing newline).
  pandas' ``read_csv`` does not drop it, with or without ``on_bad_lines="skip"``: it keeps the
  short row and pads it with NaN, so a number cut short is read as a wrong value. Every complete
  row ends with a newline, so a reader drops everything after the last newline, as
  :func:`read_iterations` does (docs/logs.md shows the same in four lines of pandas);
- the MCAP file is written in chunks that are closed (``Writer.flush``) after every iteration. A
  finished file has a summary and a footer and opens with any MCAP reader. A killed file has
  neither; read it with a *linear* scan (``mcap.reader.NonSeekingReader(f).iter_messages(
  log_time_order=False)``, stopping at the first exception), which :func:`read_mcap` does.

MCAP topics (JSON messages, each channel with a JSON schema):

| topic           | one message per   | fields                                                    |
|-----------------|-------------------|-----------------------------------------------------------|
| ``/iterations`` | trial x iteration | the CSV row                                               |
| ``/episodes``   | trial x iteration | trial, iteration, returns (Q,), contexts (Q, d_c), details |
| ``/trials``     | finished trial    | trial, seed, iterations, rollouts, final/best return, time |

The resolved configuration is stored as MCAP metadata ``config`` (key ``yaml``).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from mcap.reader import NonSeekingReader
from mcap.writer import CompressionType, Writer

CSV_NAME = "iterations.csv"
MCAP_NAME = "log.mcap"
TOPICS = ("/iterations", "/episodes", "/trials")

_SCHEMAS: dict[str, dict[str, Any]] = {
    "/episodes": {
        "type": "object",
        "properties": {
            "trial": {"type": "integer"},
            "iteration": {"type": "integer"},
            "returns": {"type": "array", "items": {"type": ["number", "null"]}},  # null: dropped
            "contexts": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
            "details": {"type": "object"},
        },
    },
    "/trials": {
        "type": "object",
        "properties": {
            **{key: {"type": "integer"} for key in ("trial", "seed", "iterations", "rollouts")},
            **{key: {"type": ["number", "null"]}  # null: none (e.g. no held-out contexts)
               for key in ("final_mean_return", "best_mean_return", "final_eval_return",
                           "wall_time")},
        },
    },
}


def _json_value(value: Any) -> Any:
    """JSON-safe scalar: NaN and infinities become None (JSON has no NaN)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _row_schema(columns: Iterable[str]) -> dict[str, Any]:
    return {
        "type": "object",
        "properties": {c: {"type": ["number", "null"]} for c in columns},
    }


class RunLog:
    """Writer of the CSV and MCAP logs of one run folder (append-only, flushed per iteration)."""

    def __init__(
        self,
        out_dir: Path,
        columns: list[str],
        config_yaml: str,
        replay: Iterable[tuple[str, dict[str, Any]]] = (),
    ) -> None:
        """Create the logs of ``out_dir``. With ``replay`` (records of an interrupted run), the
        new files are first written under temporary names, filled with the replayed records and
        only then renamed over the old ones, so that a crash while resuming loses nothing."""
        self.out_dir = Path(out_dir)
        self.columns = list(columns)
        replay = list(replay)
        suffix = ".resume" if replay else ""
        self._paths = [self.out_dir / (CSV_NAME + suffix), self.out_dir / (MCAP_NAME + suffix)]
        self._csv_file = open(self._paths[0], "w", newline="", encoding="utf-8")  # noqa: SIM115
        self._csv = csv.DictWriter(self._csv_file, fieldnames=self.columns, restval="nan",
                                   lineterminator="\n")  # not the csv module's default \r\n
        self._csv.writeheader()
        self._mcap_file = open(self._paths[1], "wb")  # noqa: SIM115
        self._mcap = Writer(self._mcap_file, compression=CompressionType.ZSTD)
        self._mcap.start(profile="", library="npss")
        self._channels: dict[str, int] = {}
        schemas = {"/iterations": _row_schema(self.columns), **_SCHEMAS}
        for topic in TOPICS:
            sid = self._mcap.register_schema(
                name=topic.strip("/"), encoding="jsonschema",
                data=json.dumps(schemas[topic]).encode(),
            )
            self._channels[topic] = self._mcap.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
        self._mcap.add_metadata("config", {"yaml": config_yaml})
        self._sequence = 0
        for topic, record in replay:
            self.write(topic, record)
        self.flush()
        if replay:
            for path in self._paths:
                os.replace(path, path.with_name(path.name.removesuffix(suffix)))

    def write(self, topic: str, record: dict[str, Any]) -> None:
        """Add one message; ``/iterations`` records also become a CSV row."""
        if topic == "/iterations":
            row = {k: record.get(k) for k in self.columns}
            self._csv.writerow({k: math.nan if v is None else v for k, v in row.items()})
            record = {k: _json_value(record.get(k, math.nan)) for k in self.columns}
        else:  # e.g. a /trials record without held-out evaluation: its NaN becomes null
            record = {k: _json_value(v) for k, v in record.items()}
        now = time.time_ns()
        self._sequence += 1
        self._mcap.add_message(
            self._channels[topic], log_time=now, publish_time=now, sequence=self._sequence,
            data=json.dumps(record, allow_nan=False, default=_json_value).encode(),
        )

    def flush(self) -> None:
        """Make every record written so far readable after a crash (closes the MCAP chunk)."""
        self._csv_file.flush()
        self._mcap.flush()
        self._mcap_file.flush()

    def close(self) -> None:
        """Finish the MCAP file (summary and footer) and close both files."""
        try:
            self._mcap.finish()
        finally:
            try:
                self._mcap_file.close()
            finally:
                self._csv_file.close()


def read_mcap(path: Path) -> tuple[dict[str, list[dict[str, Any]]], dict[str, str], bool]:
    """All decoded messages per topic, the metadata ``config`` record, and whether the file was
    complete. A truncated or killed file yields every message before the damage."""
    messages: dict[str, list[dict[str, Any]]] = {t: [] for t in TOPICS}
    metadata: dict[str, str] = {}
    complete = True
    with open(path, "rb") as f:
        data = f.read()
    reader = NonSeekingReader(io.BytesIO(data))
    try:
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            messages.setdefault(channel.topic, []).append(json.loads(message.data))
    except Exception:  # noqa: BLE001 - a truncated file ends with some decoding error
        complete = False
    try:
        for record in NonSeekingReader(io.BytesIO(data)).iter_metadata():
            if record.name == "config":
                metadata = dict(record.metadata)
    except Exception:  # noqa: BLE001
        complete = False
    return messages, metadata, complete


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and
    ``os.replace``: readers see the old file or the new one, never a torn one, and a write that
    fails (e.g. on a full disk) leaves no temporary file."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def read_iterations(path: Path) -> list[dict[str, str]]:
    """The complete rows of an ``iterations.csv`` (a partial last line is dropped)."""
    with open(path, newline="", encoding="utf-8") as f:
        text = f.read()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    rows = list(csv.DictReader(io.StringIO(text)))
    return [r for r in rows if None not in r and None not in r.values()]


__all__ = ["CSV_NAME", "MCAP_NAME", "TOPICS", "RunLog", "read_iterations", "read_mcap",
           "write_atomic"]
