"""The pilot station's audit trail on disk: ``events.jsonl`` and ``log.mcap``.

``events.jsonl``
    one JSON object per line, one line per station event (connections, disconnections with
    their reason, holds, e-stops, resets, refused messages, ...), each with ``wall`` (Unix
    time, s), ``mono`` (the station's monotonic clock, s), ``t`` (session time, s) and
    ``kind``. Every line is written and flushed as soon as the writer thread sees it, so a
    crash loses nothing already written.
``log.mcap``
    JSON channels for Foxglove: ``/events`` (the same records) and ``/pilot/state`` (the
    ``state`` message of every servo tick, as the page saw it). Log times are wall-clock Unix
    time in ns (a live session happens on the wall clock; the session time is in each
    message's ``t``). Complete once the station stops; after a crash a reader recovers every
    complete chunk (chunks are kept small).

Writing never blocks the servo loop: the loop only appends to a bounded queue, and a
background thread does the encoding and the disk writes. Should the disk stall long enough
for the queue to fill, tick states are dropped first (counted) and events only when their own
larger queue is full too; the count of dropped events is written as a ``"dropped"`` event as
soon as the disk catches up, so a gap is never silent.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import math
import queue
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = ["AuditRecorder", "default_out_dir", "json_safe", "prepare_out_dir"]

log = logging.getLogger("clusterspace.pilot")

#: Events waiting for the writer thread at most (a disk stalled this long is a fault).
EVENT_QUEUE = 20000
#: Tick states waiting at most; beyond this the newest states are dropped (and counted).
STATE_QUEUE = 2000
_CHUNK_BYTES = 64 * 1024  # small chunks: little is lost from an MCAP a crash left unfinished

_EVENT_SCHEMA = {
    "title": "clusterspace.PilotEvent",
    "description": "One pilot-station audit event (connections, holds, e-stops, refusals).",
    "type": "object",
    "properties": {"wall": {"type": "number"}, "mono": {"type": "number"},
                   "t": {"type": "number"}, "kind": {"type": "string"}},
    "required": ["wall", "t", "kind"],
}
_STATE_SCHEMA = {
    "title": "clusterspace.PilotState",
    "description": "The pilot station's state message of one servo tick (ENU, SI, radians).",
    "type": "object",
    "properties": {"t": {"type": "number"}, "tick": {"type": "integer"},
                   "held": {"type": "boolean"}, "reason": {"type": "string"}},
}


def default_out_dir(scenario: str, root: Path | str = "out/pilot") -> Path:
    """A fresh folder for one station session: ``out/pilot/<UTC time>-<scenario>``.

    Never an existing path: a numeric suffix is added if two sessions start in one second.
    """
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in Path(scenario).stem)[:60]
    base = Path(root) / f"{stamp}-{safe or 'session'}"
    path, k = base, 1
    while path.exists():
        k += 1
        path = base.with_name(f"{base.name}-{k}")
    return path


def prepare_out_dir(out: Path | str) -> Path:
    """Create the output folder, refusing one that already holds files.

    Raises
    ------
    ValueError
        If ``out`` exists and is not an empty folder (nothing of the user's is overwritten).
    """
    from clusterspace.results.folder import open_live_folder

    return open_live_folder(out, label="--out", tool="clusterspace pilot")


def json_safe(x: Any) -> Any:
    """``x`` as plain JSON values: non-finite floats as None (strict JSON has no NaN), numpy
    scalars as numbers, anything else unknown as its ``str``."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, Mapping):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    if x is None or isinstance(x, str | int | bool):
        return x
    if hasattr(x, "item") and hasattr(x, "dtype"):  # a numpy scalar or 0-d array
        return json_safe(x.item()) if getattr(x, "ndim", 0) == 0 else json_safe(x.tolist())
    return str(x)


class AuditRecorder:
    """Write the station's events and tick states to an output folder from a thread.

    Parameters
    ----------
    out : Path or str
        The session's output folder (created; must not hold files already).
    meta : dict
        Written as the MCAP ``session`` metadata record (scenario, host, speed, ...).

    Examples
    --------
    >>> import tempfile, json, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp()) / "s"
    >>> rec = AuditRecorder(d, {"scenario": "paper-fig7"})
    >>> rec.event({"wall": 1.0, "mono": 2.0, "t": 0.0, "kind": "connect", "client": 1})
    >>> rec.close()
    >>> json.loads((d / "events.jsonl").read_text())["kind"]
    'connect'
    """

    def __init__(self, out: Path | str, meta: Mapping[str, Any] | None = None):
        from mcap.writer import CompressionType, Writer

        self.out = prepare_out_dir(out)
        self.events_path = self.out / "events.jsonl"
        self.mcap_path = self.out / "log.mcap"
        self._events: queue.Queue[dict[str, Any] | None] = queue.Queue(EVENT_QUEUE)
        self._states: queue.Queue[tuple[int, str]] = queue.Queue(STATE_QUEUE)
        self.dropped_events = 0
        self.dropped_states = 0
        self.written_events = 0
        self.written_states = 0
        self._reported_drops = 0
        self._jsonl = open(self.events_path, "w", buffering=1, encoding="utf-8")
        self._fh = open(self.mcap_path, "wb")
        self._mcap = Writer(self._fh, chunk_size=_CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._mcap.start(profile="", library="clusterspace")
        # MCAP metadata values are strings: anything else as JSON, so a reader can parse it
        self._mcap.add_metadata("session", {
            str(k): v if isinstance(v, str) else json.dumps(v) for k, v in (meta or {}).items()})
        self._ch_events = self._channel("/events", _EVENT_SCHEMA)
        self._ch_state = self._channel("/pilot/state", _STATE_SCHEMA)
        self._seq = 0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="clusterspace-pilot-audit",
                                        daemon=True)
        self._thread.start()

    def _channel(self, topic: str, schema: dict[str, Any]) -> int:
        sid = self._mcap.register_schema(name=schema["title"], encoding="jsonschema",
                                         data=json.dumps(schema).encode())
        return self._mcap.register_channel(topic=topic, message_encoding="json", schema_id=sid)

    # ------------------------------------------------------------------ producer side (loop)
    def event(self, ev: Mapping[str, Any]) -> None:
        """Queue one event (a station event sink: never blocks, never raises on a full queue)."""
        if self._closed:
            return
        try:
            self._events.put_nowait(dict(ev))
        except queue.Full:
            self.dropped_events += 1

    def state(self, wall_ns: int, text: str) -> None:
        """Queue one tick's ``state`` message (already JSON text); dropped if the disk lags."""
        if self._closed:
            return
        try:
            self._states.put_nowait((wall_ns, text))
        except queue.Full:
            self.dropped_states += 1

    # ------------------------------------------------------------------ writer thread
    def _write_event(self, ev: dict[str, Any]) -> None:
        line = json.dumps(json_safe(ev), allow_nan=False, ensure_ascii=True)
        self._jsonl.write(line + "\n")
        self._jsonl.flush()
        ns = round(float(ev.get("wall") or 0.0) * 1e9)
        self._mcap.add_message(self._ch_events, ns, line.encode(), ns, self._seq)
        self._seq += 1
        self.written_events += 1

    def _drain_states(self) -> None:
        while True:
            try:
                ns, text = self._states.get_nowait()
            except queue.Empty:
                return
            self._mcap.add_message(self._ch_state, ns, text.encode(), ns, self._seq)
            self._seq += 1
            self.written_states += 1

    def _run(self) -> None:
        while True:
            try:
                ev = self._events.get(timeout=0.2)
            except queue.Empty:
                ev = {}
            try:
                if ev is None:  # close() asked: write what is left, then stop
                    self._drain_states()
                    return
                if ev:
                    self._write_event(ev)
                if self.dropped_events > self._reported_drops:
                    n = self.dropped_events - self._reported_drops
                    self._reported_drops = self.dropped_events
                    last = ev or {"wall": 0.0, "t": 0.0}
                    self._write_event({"wall": last.get("wall", 0.0), "mono": None,
                                       "t": last.get("t", 0.0), "kind": "dropped",
                                       "events": n})
                self._drain_states()
            except Exception:  # a full disk must not kill the thread silently
                log.exception("pilot audit log write failed")

    def close(self) -> None:
        """Write everything queued, finish the MCAP file and close both files."""
        if self._closed:
            return
        self._closed = True
        while True:
            try:
                self._events.put(None, timeout=1.0)
                break
            except queue.Full:
                if not self._thread.is_alive():
                    break
        self._thread.join(30.0)
        try:
            self._mcap.finish()
        finally:
            self._fh.close()
            self._jsonl.close()
