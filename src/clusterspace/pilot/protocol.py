"""The pilot station's WebSocket protocol: every message the page may send, validated.

Messages are JSON objects with a ``type``. A message that is not JSON, has an unknown type,
misses a field, carries an extra one or a value out of range is rejected as a whole with a
:class:`ProtocolError` (a ``ValueError``) naming the field; the station then replies
``{"type": "error", ...}`` and changes nothing.

Page -> station
---------------
``heartbeat``   ``{seq, t, visible}``: the page is alive (sent every 100 ms); answered by
                ``pong`` echoing ``seq`` and ``t`` (the page measures the round trip).
``pilot``       ``{vx, vy, wz, grow, vz, pitch, roll, deadman, source}``: the operator's
                cluster-velocity demand, each axis in [-1, 1] (a fraction of the station's
                rate limit); ``vx`` east, ``vy`` north, ``wz`` counter-clockwise turn, ``grow``
                resize; 3-D clusters only: ``vz`` climb (``zc``), ``pitch`` and ``roll`` (the
                rates of ``pitchc``, ``rollc``). A non-zero axis the cluster does not have
                (``vz`` for a planar cluster, ``roll`` for a line) is refused by the station.
                Sent every 50 ms in pilot mode; outside it (a page that has not yet seen a
                mode change) it is ignored.
``mode``        ``{mode}``: ``"setpoint"``, ``"pilot"`` or ``"trajectory"``.
``setpoint``    ``{values: {name: value}}``: new setpoints in SI units (metres, radians).
``trajectory``  ``{action}``: ``"start"`` (from the trajectory's beginning), ``"pause"``,
                ``"resume"``.
``estop``       latch zero robot commands (any page may send it); ``reset`` clears the latch
                into a held state that needs a fresh start action (only the page in control).
``take_control`` make this page the one in control; the page that held it becomes a viewer.
``visibility``  ``{visible}``: the page was hidden or shown (``visibilitychange``/``pagehide``).
``gamepad``     ``{connected, id}``: a gamepad was connected or disconnected.

Only the page in control may send ``pilot``, ``mode``, ``setpoint``, ``trajectory`` and
``reset``; from any other page (a viewer) they change nothing and are answered with an
``error`` saying why. ``estop``, ``take_control`` and ``heartbeat`` are accepted from every page.

Station -> page: ``init`` (the cluster, its variables and units, the scenario's obstacles, and
the page's own client ``id``), ``state`` (one per servo tick, naming the page in control and
how many pages are connected), ``pong``, ``ack`` and ``error``.
"""

from __future__ import annotations

import json
import math
import re
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

__all__ = ["MAX_MESSAGE_BYTES", "MAX_NESTING", "Message", "ProtocolError", "parse_message"]

#: Larger frames are refused before parsing (a setpoint message for 12 variables is ~300 B).
MAX_MESSAGE_BYTES = 16384
#: Deeper JSON nesting is refused before parsing (every valid message nests at most 2 deep).
MAX_NESTING = 8
#: Numbers beyond this magnitude are refused (no valid field comes near it).
MAX_MAGNITUDE = 1e9

Axis = Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False)]
#: A finite number of bounded size (setpoint values, page clock readings).
Number = Annotated[float, Field(ge=-MAX_MAGNITUDE, le=MAX_MAGNITUDE, allow_inf_nan=False)]


class ProtocolError(ValueError):
    """A message from the page that the station refuses; nothing was changed."""


class _Msg(BaseModel):
    # Strict: a wrong JSON type is refused, never coerced ("true" or 1 is not a held deadman).
    model_config = ConfigDict(extra="forbid", strict=True)


class Heartbeat(_Msg):
    type: Literal["heartbeat"]
    seq: int = Field(ge=0, le=2**53)
    t: Number
    visible: bool = True


class Pilot(_Msg):
    type: Literal["pilot"]
    vx: Axis = 0.0
    vy: Axis = 0.0
    wz: Axis = 0.0
    grow: Axis = 0.0
    vz: Axis = 0.0
    pitch: Axis = 0.0
    roll: Axis = 0.0
    deadman: bool
    source: Literal["keyboard", "gamepad"] = "keyboard"


class Mode(_Msg):
    type: Literal["mode"]
    mode: Literal["setpoint", "pilot", "trajectory"]


class SetpointMessage(_Msg):
    type: Literal["setpoint"]
    values: dict[Annotated[str, Field(max_length=64)], Number] = Field(min_length=1, max_length=64)


class Trajectory(_Msg):
    type: Literal["trajectory"]
    action: Literal["start", "pause", "resume"]


class EStop(_Msg):
    type: Literal["estop"]


class Reset(_Msg):
    type: Literal["reset"]


class TakeControl(_Msg):
    type: Literal["take_control"]


class Visibility(_Msg):
    type: Literal["visibility"]
    visible: bool


class Gamepad(_Msg):
    type: Literal["gamepad"]
    connected: bool
    id: str = Field(default="", max_length=200)


Message = Annotated[
    Heartbeat | Pilot | Mode | SetpointMessage | Trajectory | EStop | Reset | TakeControl
    | Visibility | Gamepad,
    Field(discriminator="type"),
]
_ADAPTER: TypeAdapter[Any] = TypeAdapter(Message)


def _describe(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors()[:3]:
        loc = ".".join(str(x) for x in err["loc"]) or "message"
        parts.append(f"{loc}: {err['msg']}")
    return "; ".join(parts)


_JSON_TOKEN = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{}]')


def nesting_depth(raw: str) -> int:
    """The deepest ``[``/``{`` nesting in a JSON text, brackets inside strings ignored.

    Cheap for every frame: only a text with more than :data:`MAX_NESTING` brackets in all is
    scanned, and the scan is one regular expression over the text.
    """
    if raw.count("[") + raw.count("{") <= MAX_NESTING:
        return raw.count("[") + raw.count("{")
    depth = deepest = 0
    for tok in _JSON_TOKEN.finditer(raw):
        c = tok.group()
        if c in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif c in "]}":
            depth -= 1
    return deepest


def parse_message(raw: str | bytes) -> Any:
    """Parse and validate one message from the page.

    Parameters
    ----------
    raw : str or bytes
        The WebSocket text frame.

    Returns
    -------
    Heartbeat | Pilot | Mode | SetpointMessage | Trajectory | EStop | Reset | TakeControl
    | Visibility | Gamepad
        The validated message.

    Raises
    ------
    ProtocolError
        If the frame is too large, not a JSON object, or fails validation; the message names
        the offending field.
    """
    if len(raw) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"message: larger than {MAX_MESSAGE_BYTES} bytes")
    if isinstance(raw, bytes | bytearray):
        try:
            raw = bytes(raw).decode("utf-8")
        except UnicodeDecodeError:
            raise ProtocolError("message: not UTF-8 text") from None
    if nesting_depth(raw) > MAX_NESTING:
        raise ProtocolError(f"message: JSON nested deeper than {MAX_NESTING} levels")
    try:
        data = json.loads(raw, parse_constant=lambda c: math.nan)
    except (ValueError, RecursionError) as exc:
        raise ProtocolError(f"message: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ProtocolError("message: expected a JSON object with a 'type'")
    if "type" not in data:
        raise ProtocolError("type: missing; expected one of heartbeat, pilot, mode, setpoint, "
                            "trajectory, estop, reset, take_control, visibility, gamepad")
    try:
        return _ADAPTER.validate_python(data)
    except ValidationError as exc:
        raise ProtocolError(_describe(exc)) from None
