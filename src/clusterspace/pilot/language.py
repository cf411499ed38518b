"""The pilot station's command language: one grammar for typed and spoken commands.

A command is a short English phrase about the cluster as one body::

    move north five meters          turn to heading ninety        stretch p to twelve
    go forward 2.5 m                turn left thirty degrees      set beta to -60
    make the triangle wider         form a line                   follow the circle
    hold                            stop                          yes / no

The grammar is defined once, here, as a small tree of expressions (:class:`Words`,
:class:`Seq`, :class:`Alt`, :class:`Opt`, :class:`Tag`, :class:`Num`) built from the cluster's
own variables (:func:`command_grammar`). The same tree parses typed text
(:func:`parse_command`) and renders the JSGF grammar that constrains the speech recognizer
(:func:`jsgf_grammar`), so what can be said and what can be typed never drift apart. Typed text
may use digits, signs, decimals and unit symbols ("2.5 m", "-60", "90°"); they are spelled out
in words (:func:`normalize`) before parsing.

A parsed :class:`Command` is turned into the pilot station's own validated messages by
:class:`VerbalCommander` (a setpoint, a trajectory action, an e-stop): commands go through the
same validation and limits as the page's setpoint form. Every command except ``stop`` is only
proposed: the station answers with a read-back and applies it when the operator confirms.
``stop`` latches the e-stop at once. See ``docs/voice.md`` for the grammar and the decisions.
"""

from __future__ import annotations

import itertools
import json
import math
import re
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

__all__ = [
    "Command",
    "CommandError",
    "VerbalCommander",
    "command_grammar",
    "jsgf_grammar",
    "normalize",
    "number_words",
    "parse_command",
    "spoken_name",
    "words_to_number",
]

# ---------------------------------------------------------------------------- numbers
DIGITS = ("zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine")
TEENS = ("ten", "eleven", "twelve", "thirteen", "fourteen", "fifteen", "sixteen", "seventeen",
         "eighteen", "nineteen")
TENS = ("twenty", "thirty", "forty", "fifty", "sixty", "seventy", "eighty", "ninety")
MINUS = ("minus", "negative")
#: Largest magnitude a command's number may have (integer part), as words go up to 999.
MAX_NUMBER = 999


class CommandError(ValueError):
    """A command that cannot be parsed or applied; the message says what was expected."""


def number_words(value: float) -> list[str]:
    """Spell a number in the grammar's words ("12.5" -> twelve point five).

    Parameters
    ----------
    value : float
        At most :data:`MAX_NUMBER` in magnitude; up to two decimals are kept.

    Examples
    --------
    >>> number_words(-120.25)
    ['minus', 'one', 'hundred', 'twenty', 'point', 'two', 'five']
    """
    if not math.isfinite(value) or abs(value) >= MAX_NUMBER + 1:
        raise CommandError(f"number {value!r}: expected a number between -{MAX_NUMBER} and "
                           f"{MAX_NUMBER}")
    words: list[str] = ["minus"] if value < 0 else []
    text = f"{abs(value):.2f}".rstrip("0").rstrip(".")
    whole, _, frac = text.partition(".")
    n = int(whole)
    if n >= 100:
        words += [DIGITS[n // 100], "hundred"]
        n %= 100
        if n == 0:
            whole = ""
    if whole:
        if n < 10 and not (words and words[-1] == "hundred" and n == 0):
            words.append(DIGITS[n])
        elif n < 20:
            words.append(TEENS[n - 10])
        else:
            words.append(TENS[n // 10 - 2])
            if n % 10:
                words.append(DIGITS[n % 10])
    if frac:
        words += ["point", *(DIGITS[int(c)] for c in frac)]
    return words


def words_to_number(words: list[str]) -> float:
    """The value of a number in the grammar's words (the inverse of :func:`number_words`).

    Examples
    --------
    >>> words_to_number("minus one hundred and twenty point five".split())
    -120.5
    """
    sign, i = 1.0, 0
    if words and words[0] in MINUS:
        sign, i = -1.0, 1
    total = 0
    part = 0
    while i < len(words) and words[i] != "point":
        w = words[i]
        if w in DIGITS:
            part += DIGITS.index(w)
        elif w in TEENS:
            part += 10 + TEENS.index(w)
        elif w in TENS:
            part += 10 * (TENS.index(w) + 2)
        elif w == "hundred":
            total += part * 100
            part = 0
        elif w != "and":
            raise CommandError(f"number: unexpected word {w!r}")
        i += 1
    value = float(total + part)
    if i < len(words):  # "point" then digits
        digits = "".join(str(DIGITS.index(w)) for w in words[i + 1:])
        value += float("0." + digits)
    return sign * value


# ---------------------------------------------------------------------------- expressions
class Expr:
    """A grammar expression: matches word sequences, renders as JSGF."""

    def match(self, toks: list[str], i: int, env: _Env) -> Iterator[tuple[int, dict]]:
        raise NotImplementedError

    def jsgf(self) -> str:
        raise NotImplementedError


@dataclass
class _Env:
    rules: dict[str, Expr]
    furthest: int = 0
    expected: set[str] = field(default_factory=set)

    def fail(self, i: int, what: str) -> None:
        if i > self.furthest:
            self.furthest, self.expected = i, {what}
        elif i == self.furthest:
            self.expected.add(what)


@dataclass
class Words(Expr):
    """A literal word or word sequence."""

    text: str

    def match(self, toks, i, env):
        words = self.text.split()
        for k, w in enumerate(words):
            if i + k >= len(toks) or toks[i + k] != w:
                env.fail(i + k, w)
                return
        yield i + len(words), {}

    def jsgf(self) -> str:
        return self.text


@dataclass
class Seq(Expr):
    """The items one after another."""

    items: tuple[Expr, ...]

    def __init__(self, *items: Expr | str) -> None:
        self.items = tuple(_expr(x) for x in items)

    def match(self, toks, i, env):
        def go(k: int, j: int, bound: dict) -> Iterator[tuple[int, dict]]:
            if k == len(self.items):
                yield j, bound
                return
            for j2, b2 in self.items[k].match(toks, j, env):
                yield from go(k + 1, j2, {**bound, **b2})
        yield from go(0, i, {})

    def jsgf(self) -> str:
        return " ".join(_group(x) for x in self.items)


@dataclass
class Alt(Expr):
    """One of the options."""

    options: tuple[Expr, ...]

    def __init__(self, *options: Expr | str) -> None:
        self.options = tuple(_expr(x) for x in options)

    def match(self, toks, i, env):
        for opt in self.options:
            yield from opt.match(toks, i, env)

    def jsgf(self) -> str:
        return "(" + " | ".join(o.jsgf() for o in self.options) + ")"


@dataclass
class Opt(Expr):
    """The item or nothing."""

    item: Expr

    def __init__(self, item: Expr | str) -> None:
        self.item = _expr(item)

    def match(self, toks, i, env):
        yield from self.item.match(toks, i, env)
        yield i, {}

    def jsgf(self) -> str:
        return "[" + self.item.jsgf() + "]"


@dataclass
class Tag(Expr):
    """The item, recording ``key = value`` when it matches."""

    key: str
    value: Any
    item: Expr

    def __init__(self, key: str, value: Any, item: Expr | str) -> None:
        self.key, self.value, self.item = key, value, _expr(item)

    def match(self, toks, i, env):
        for j, b in self.item.match(toks, i, env):
            yield j, {**b, self.key: self.value}

    def jsgf(self) -> str:
        return self.item.jsgf()


@dataclass
class Rule(Expr):
    """A reference to a named rule (rendered ``<name>`` in JSGF)."""

    name: str

    def match(self, toks, i, env):
        yield from env.rules[self.name].match(toks, i, env)

    def jsgf(self) -> str:
        return f"<{self.name}>"


@dataclass
class Num(Expr):
    """A number in words, recorded under ``key`` (its words, evaluated after the parse)."""

    key: str = "number"

    def match(self, toks, i, env):
        for j, _ in env.rules["number"].match(toks, i, env):
            yield j, {self.key: toks[i:j]}

    def jsgf(self) -> str:
        return "<number>"


def _expr(x: Expr | str) -> Expr:
    return Words(x) if isinstance(x, str) else x


def _group(x: Expr) -> str:
    s = x.jsgf()
    return s if isinstance(x, Words | Rule | Num | Alt | Opt) or " " not in s else f"({s})"


def _words(words: tuple[str, ...] | list[str]) -> Alt:
    return Alt(*words)


# ---------------------------------------------------------------------------- the grammar
#: Directions of a move: world (ENU) or relative to the cluster's heading, as unit vectors
#: (east, north) or (forward, left).
WORLD_DIRECTIONS = {"north": (0.0, 1.0), "south": (0.0, -1.0), "east": (1.0, 0.0),
                    "west": (-1.0, 0.0)}
BODY_DIRECTIONS = {"forward": (1.0, 0.0), "ahead": (1.0, 0.0), "back": (-1.0, 0.0),
                   "backward": (-1.0, 0.0), "left": (0.0, 1.0), "right": (0.0, -1.0)}
LENGTH_UNITS = ("meters", "meter", "metres", "metre")
ANGLE_UNITS = ("degrees", "degree")
#: Resize words: (which shape variables, factor).
RESIZE = {"wider": ("angle", 1.25), "narrower": ("angle", 0.8), "bigger": ("length", 1.25),
          "larger": ("length", 1.25), "smaller": ("length", 0.8)}
SHAPE_NOUNS = ("triangle", "line", "cluster", "formation", "shape")
FORMATIONS = ("line", "triangle")
TRAJECTORY_NOUNS = ("circle", "trajectory", "path")
YES = ("yes", "confirm")
SET_VERBS = ("stretch", "set", "change", "make")
NO = ("no", "cancel")

#: How cluster-variable names are said: whole names, then prefixes and letters.
_SPOKEN_NAMES = {"xc": "x", "yc": "y", "zc": "z", "thc": "heading", "yawc": "yaw",
                 "pitchc": "pitch", "rollc": "roll"}
_SPOKEN_PARTS = {"rel": "relative", "l": "l"}


def spoken_name(var: str) -> str:
    """How a cluster variable is said: ``"p"``, ``"beta"``, ``"phi one"``, ``"x"`` for xc.

    Examples
    --------
    >>> spoken_name("phi1"), spoken_name("thc"), spoken_name("rel_yaw2"), spoken_name("L")
    ('phi one', 'heading', 'relative yaw two', 'l')
    """
    if var in _SPOKEN_NAMES:
        return _SPOKEN_NAMES[var]
    words = []
    for part in var.lower().split("_"):
        m = re.fullmatch(r"([a-z]+)(\d*)", part)
        if m is None:
            words.append(part)
            continue
        words.append(_SPOKEN_PARTS.get(m.group(1), m.group(1)))
        if m.group(2):
            words += number_words(float(m.group(2)))
    return " ".join(words)


def command_grammar(cluster: Any, *, known: Callable[[str], bool] | None = None
                    ) -> dict[str, Expr]:
    """The command grammar for one cluster, as named rules (``"command"`` is the top).

    Parameters
    ----------
    cluster : Cluster
        Its variables (names and units) fill the ``<variable>`` rule.
    known : callable, optional
        ``known(word)`` says whether a recognizer can say the word; variables whose spoken
        name has an unknown word are left out (default: every variable is in).
    """
    names = []
    for var in cluster.cluster_vars:
        said = spoken_name(var)
        if known is None or all(known(w) for w in said.split()):
            names.append(Tag("var", var, said))
    nonzero = DIGITS[1:]
    rules: dict[str, Expr] = {
        "digit": _words(DIGITS),
        "below100": Alt(Rule("digit"), _words(TEENS),
                        Seq(_words(TENS), Opt(_words(nonzero)))),
        "integer": Alt(Seq(_words(nonzero), "hundred", Opt(Seq(Opt("and"), Rule("below100")))),
                       Rule("below100")),
        "number": Seq(Opt(_words(MINUS)), Rule("integer"),
                      Opt(Seq("point", Rule("digit"), Opt(Rule("digit"))))),
        "length_unit": Tag("unit", "m", _words(LENGTH_UNITS)),
        "angle_unit": Tag("unit", "deg", _words(ANGLE_UNITS)),
        "variable": Alt(*names),
        "stop": Tag("kind", "stop", Alt("emergency stop", "stop")),
        "hold": Tag("kind", "hold", Seq("hold", Opt(Alt("position", "here")))),
        "move": Tag("kind", "move", Seq(
            _words(("move", "go")), Opt("the cluster"),
            Alt(*(Tag("dir", d, d) for d in (*WORLD_DIRECTIONS, *BODY_DIRECTIONS))),
            Num(), Opt(Rule("length_unit")))),
        "turn": Alt(
            Tag("kind", "turn_to", Seq("turn", Alt(Seq("to", Opt("heading")), "heading"), Num(),
                                       Opt(Rule("angle_unit")))),
            Tag("kind", "turn_by", Seq("turn", Alt(Tag("dir", "left", "left"),
                                                   Tag("dir", "right", "right")),
                                       Num(), Opt(Rule("angle_unit"))))),
        "set": Tag("kind", "set", Seq(
            _words(SET_VERBS), Opt("the"), Rule("variable"), Opt("to"),
            Num(), Opt(Alt(Rule("length_unit"), Rule("angle_unit"))))),
        "resize": Tag("kind", "resize", Seq(
            "make", Opt("the"), Alt(*(Tag("noun", n, n) for n in SHAPE_NOUNS)),
            Alt(*(Tag("how", w, w) for w in RESIZE)))),
        "form": Tag("kind", "form", Seq("form", Opt("a"), Alt(*(Tag("shape", s, s)
                                                               for s in FORMATIONS)))),
        "follow": Tag("kind", "follow", Seq("follow", Opt("the"), _words(TRAJECTORY_NOUNS))),
        "pause": Alt(Tag("kind", "pause", "pause"), Tag("kind", "resume", "resume")),
        "answer": Alt(Tag("kind", "yes", _words(YES)), Tag("kind", "no", _words(NO))),
    }
    rules["command"] = Alt(*(Rule(r) for r in ("stop", "hold", "move", "turn", "set", "resize",
                                               "form", "follow", "pause", "answer")))
    return rules


def jsgf_grammar(cluster: Any, *, known: Callable[[str], bool] | None = None) -> str:
    """The JSGF text of :func:`command_grammar` (public rule ``<command>``)."""
    rules = command_grammar(cluster, known=known)
    lines = ["#JSGF V1.0;", "grammar clusterspace;", ""]
    for name, expr in rules.items():
        if name == "command":
            continue
        lines.append(f"<{name}> = {expr.jsgf()};")
    lines.insert(3, f"public <command> = {rules['command'].jsgf()};")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- typed text
_UNIT_SYMBOLS = {"m": "meters", "deg": "degrees", "°": "degrees", "degs": "degrees"}
_NUMBER = re.compile(r"^[-+]?(\d+(\.\d*)?|\.\d+)")


def normalize(text: str) -> list[str]:
    """Typed text as grammar words: lower case, digits spelled out, unit symbols as words.

    Examples
    --------
    >>> normalize("Go North 2.5m!")
    ['go', 'north', 'two', 'point', 'five', 'meters']
    >>> normalize("turn to heading 90°")
    ['turn', 'to', 'heading', 'ninety', 'degrees']
    """
    text = text.lower().replace("°", " ° ").replace("e-stop", "emergency stop")
    out: list[str] = []
    for raw in re.split(r"[\s,;!?]+", text):
        tok = raw.strip(".\"'()")
        if not tok:
            continue
        m = _NUMBER.match(tok)
        if m:
            try:
                out += number_words(float(m.group(0)))
            except CommandError:
                raise CommandError(f"number {m.group(0)!r}: expected a number between "
                                   f"-{MAX_NUMBER} and {MAX_NUMBER}") from None
            tok = tok[m.end():]
            if not tok:
                continue
        out.append(_UNIT_SYMBOLS.get(tok, tok))
    return out


# ---------------------------------------------------------------------------- commands
@dataclass(frozen=True)
class Command:
    """One parsed command.

    Attributes
    ----------
    kind : str
        ``stop``, ``hold``, ``move``, ``turn_to``, ``turn_by``, ``set``, ``resize``, ``form``,
        ``follow``, ``pause``, ``resume``, ``yes``, ``no``.
    words : tuple of str
        The words parsed.
    number : float or None
        The command's number, in the unit said (or the variable's default unit).
    unit : str or None
        ``"m"`` or ``"deg"`` if a unit was said.
    var, dir, noun, how, shape : str or None
        The variable, direction, shape noun, resize word or formation named.
    """

    kind: str
    words: tuple[str, ...]
    number: float | None = None
    unit: str | None = None
    var: str | None = None
    dir: str | None = None
    noun: str | None = None
    how: str | None = None
    shape: str | None = None

    @property
    def text(self) -> str:
        return " ".join(self.words)


def _describe_expected(expected: set[str]) -> str:
    num = set(DIGITS) | set(TEENS) | set(TENS)
    parts = []
    if expected & num:
        parts.append("a number")
    dirs = set(WORLD_DIRECTIONS) | set(BODY_DIRECTIONS)
    if expected & dirs:
        parts.append("a direction (" + ", ".join(sorted(expected & dirs)) + ")")
    rest = sorted(expected - num - dirs - set(MINUS) - {"point", "hundred", "and"})
    if rest:
        parts.append(" or ".join(f"{w!r}" for w in rest[:12]))
    return " or ".join(parts) if parts else "the end of the command"


def parse_command(text: str | list[str], cluster: Any) -> Command:
    """Parse one command, typed or recognized, for ``cluster``.

    Parameters
    ----------
    text : str or list of str
        Typed text (digits allowed: normalized by :func:`normalize`) or recognized words.
    cluster : Cluster
        The cluster whose variables the command may name.

    Raises
    ------
    CommandError
        The text is not a command: the message names the word where it went wrong and what
        was expected there.

    Examples
    --------
    >>> import clusterspace as cs
    >>> c = parse_command("stretch p to twelve", cs.cluster("triangle3"))
    >>> c.kind, c.var, c.number
    ('set', 'p', 12.0)
    >>> parse_command("move north five", cs.cluster("triangle3")).dir
    'north'
    """
    toks = normalize(text) if isinstance(text, str) else [w.lower() for w in text]
    if not toks:
        raise CommandError("command: empty; expected a command such as 'move north five "
                           "meters', 'turn to heading ninety', 'hold' or 'stop'")
    rules = command_grammar(cluster)
    env = _Env(rules)
    for j, bound in rules["command"].match(toks, 0, env):
        if j == len(toks):
            number = words_to_number(bound["number"]) if "number" in bound else None
            return Command(kind=bound["kind"], words=tuple(toks), number=number,
                           unit=bound.get("unit"), var=bound.get("var"), dir=bound.get("dir"),
                           noun=bound.get("noun"), how=bound.get("how"),
                           shape=bound.get("shape"))
        env.fail(j, "<end>")
    at = env.furthest
    where = f"after {' '.join(toks[:at])!r}" if at else "at the start"
    got = f"got {toks[at]!r}" if at < len(toks) else "got nothing more"
    expected = env.expected - {"<end>"}
    if at == 0:
        what = ("a command (move, go, turn, stretch, set, change, make, form, follow, hold, "
                "pause, resume, stop)")
    elif toks[0] in SET_VERBS and at == 1 + (toks[1:2] == ["the"]) and not (
            toks[0] == "make" and toks[1:2] == ["the"] and at == 2 and expected & set(SHAPE_NOUNS)):
        what = "a cluster variable (" + ", ".join(
            f"{spoken_name(v)!r}" for v in cluster.cluster_vars) + ")"
    else:
        what = _describe_expected(expected)
    raise CommandError(f"command {' '.join(toks)!r}: {where}: expected {what}, {got}")


# ---------------------------------------------------------------------------- messages
class _Msg(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class CommandMessage(_Msg):
    """``{type: "command", text, source}``: a typed or spoken command to read back."""

    type: Literal["command"]
    text: str = Field(min_length=1, max_length=300)
    source: Literal["typed", "spoken"] = "typed"


class ConfirmMessage(_Msg):
    """``{type: "confirm", id, accept}``: apply (or drop) the proposed command ``id``."""

    type: Literal["confirm"]
    id: int = Field(ge=0, le=2**53)
    accept: bool = True


class VoiceMessage(_Msg):
    """``{type: "voice", action, rate}``: start or stop streaming microphone audio.

    Between ``start`` and ``stop`` the page sends binary frames: mono 16-bit little-endian
    PCM at ``rate`` Hz.
    """

    type: Literal["voice"]
    action: Literal["start", "stop"]
    rate: int = Field(default=16000, ge=8000, le=48000)


VERBAL_TYPES = ("command", "confirm", "voice")
_VERBAL: TypeAdapter[Any] = TypeAdapter(CommandMessage | ConfirmMessage | VoiceMessage)


def parse_verbal_message(raw: str) -> Any | None:
    """A validated command, confirm or voice message, or None if ``raw`` is another type.

    Raises
    ------
    ValueError
        A command, confirm or voice message with a missing, extra or bad field (named).
    """
    if not any(f'"{t}"' in raw for t in VERBAL_TYPES):
        return None
    try:
        data = json.loads(raw)
    except ValueError:
        return None  # the station's own parser reports it
    if not isinstance(data, dict) or data.get("type") not in VERBAL_TYPES:
        return None
    try:
        return _VERBAL.validate_python(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(x) for x in err["loc"][1:]) or "message"
        raise ValueError(f"{data['type']} {loc}: {err['msg']}") from None


# ---------------------------------------------------------------------------- the commander
#: Seconds a proposed command waits for confirmation before it is dropped.
CONFIRM_TIMEOUT = 30.0
#: "form a line" bends the triangle to this angle (180 degrees is a singular configuration).
LINE_ANGLE = math.radians(170.0)
#: "form a triangle": equilateral.
TRIANGLE_ANGLE = math.radians(60.0)


@dataclass
class Proposal:
    """A command read back to the operator and awaiting confirmation."""

    id: int
    client: int
    command: Command
    message: Any  # the station message to apply
    readback: str
    made: float


def _fmt(value: float, unit: str) -> str:
    if unit == "rad":
        return f"{math.degrees(value):.4g} degrees"
    return f"{value:.4g} meters"


class VerbalCommander:
    """Typed and spoken commands for one pilot station: parse, read back, confirm, apply.

    Parameters
    ----------
    station : PilotStation
        The station the commands drive; every command becomes one of its own messages
        (``setpoint``, ``trajectory``, ``estop``) and is applied with ``station.handle``, so
        the same validation, limits and operator rules apply.
    clock : callable
        Monotonic clock, seconds (confirmation timeout).
    """

    def __init__(self, station: Any, clock: Callable[[], float] = time.monotonic) -> None:
        self.station = station
        self.clock = clock
        self.pending: dict[int, Proposal] = {}  # client -> its proposal
        self._ids = itertools.count(1)

    # -- planning: a command as a station message ---------------------------------------
    def _current(self) -> np.ndarray:
        st = self.station
        if st.samples:
            return np.asarray(st.samples[-1].C_des, dtype=float).copy()
        return np.asarray(st.live.trajectory(0.0)[0], dtype=float).copy()

    def _shape_vars(self, which: str) -> list[str]:
        cl = self.station.cluster
        want = "rad" if which == "angle" else "m"
        return [v for v, k, u in zip(cl.cluster_vars, cl.kinds, cl.units, strict=True)
                if k == "shape" and u == want and self._controlled(v)]

    def _controlled(self, var: str) -> bool:
        controlled = self.station.live.controlled
        return controlled is None or var in controlled

    def _setpoint(self, values: dict[str, float], readback: str) -> tuple[Any, str]:
        from clusterspace.pilot.motion import check_setpoint
        from clusterspace.pilot.protocol import SetpointMessage

        st = self.station
        cl = st.cluster
        for var in values:
            if not self._controlled(var):
                raise CommandError(f"{spoken_name(var)} ({var}): not controlled in this "
                                   f"scenario; expected one of "
                                   f"{[spoken_name(v) for v in st.live.controlled]}")
        C = self._current()
        for var, value in values.items():
            C[cl.index(var)] = value
        # The page's setpoint form and this path share the station's own check: a target
        # that the station would refuse is refused before it is read back.
        C = check_setpoint(cl, C, st.limits, min_separation=st.min_separation)
        values = {v: float(C[cl.index(v)]) for v in values}
        return SetpointMessage(type="setpoint", values=values), readback

    def plan(self, cmd: Command) -> tuple[Any, str]:
        """The station message for ``cmd`` and its read-back, validated against now.

        Raises
        ------
        CommandError or ValueError
            The command does not fit this cluster or scenario, or its target fails the
            station's setpoint checks (the message says why).
        """
        from clusterspace.pilot.protocol import EStop, Trajectory

        cl = self.station.cluster
        C = self._current()
        units = dict(zip(cl.cluster_vars, cl.units, strict=True))
        if cmd.kind == "stop":
            return EStop(type="estop"), "emergency stop"
        if cmd.kind == "hold":
            values = {v: float(C[cl.index(v)]) for v in cl.cluster_vars if self._controlled(v)}
            return self._setpoint(values, "hold: stay at the current setpoint")
        if cmd.kind == "move":
            if cmd.unit not in (None, "m"):
                raise CommandError(f"move: distance in {cmd.unit}; expected meters")
            for need in ("xc", "yc"):
                if need not in cl.cluster_vars:
                    raise CommandError(f"move: this cluster ({cl.name}) has no {need}")
            dist = float(cmd.number)
            if cmd.dir in WORLD_DIRECTIONS:
                ex, ey = WORLD_DIRECTIONS[cmd.dir]
            else:
                heading_var = "thc" if "thc" in cl.cluster_vars else "yawc"
                th = float(C[cl.index(heading_var)]) if heading_var in cl.cluster_vars else 0.0
                f, l_ = BODY_DIRECTIONS[cmd.dir]
                ex = f * math.cos(th) - l_ * math.sin(th)
                ey = f * math.sin(th) + l_ * math.cos(th)
            x = float(C[cl.index("xc")]) + dist * ex
            y = float(C[cl.index("yc")]) + dist * ey
            return self._setpoint({"xc": x, "yc": y},
                                  f"move {cmd.dir} {dist:.4g} meters, to x {x:.4g}, "
                                  f"y {y:.4g} meters")
        if cmd.kind in ("turn_to", "turn_by"):
            var = "thc" if "thc" in cl.cluster_vars else "yawc"
            if var not in cl.cluster_vars:
                raise CommandError(f"turn: this cluster ({cl.name}) has no heading")
            if cmd.unit not in (None, "deg"):
                raise CommandError(f"turn: angle in {cmd.unit}; expected degrees")
            angle = math.radians(float(cmd.number))
            if cmd.kind == "turn_by":
                sign = 1.0 if cmd.dir == "left" else -1.0  # ENU: left is counter-clockwise
                target = float(C[cl.index(var)]) + sign * angle
                said = f"turn {cmd.dir} {cmd.number:.4g} degrees"
            else:
                target = angle
                said = f"turn to heading {cmd.number:.4g} degrees"
            target = math.atan2(math.sin(target), math.cos(target))
            return self._setpoint({var: target}, f"{said}, to {math.degrees(target):.4g} "
                                  "degrees")
        if cmd.kind == "set":
            var = str(cmd.var)
            unit = units[var]
            want = "m" if unit == "m" else "deg"
            if cmd.unit is not None and cmd.unit != want:
                raise CommandError(f"{spoken_name(var)} ({var}): expected "
                                   f"{'meters' if want == 'm' else 'degrees'}, got "
                                   f"{'meters' if cmd.unit == 'm' else 'degrees'}")
            value = math.radians(float(cmd.number)) if unit == "rad" else float(cmd.number)
            return self._setpoint({var: value},
                                  f"set {spoken_name(var)} to {_fmt(value, unit)}")
        if cmd.kind == "resize":
            noun = str(cmd.noun)
            kind_noun = cl.name.rstrip("0123456789_").split("_")[0]
            if noun in ("triangle", "line") and not cl.name.startswith(noun):
                raise CommandError(f"make the {noun} {cmd.how}: this cluster is a {cl.name}; "
                                   f"expected 'make the {kind_noun} {cmd.how}' or 'make the "
                                   f"cluster {cmd.how}'")
            which, factor = RESIZE[str(cmd.how)]
            vars_ = self._shape_vars(which) or self._shape_vars("length")
            if not vars_:
                raise CommandError(f"make the {noun} {cmd.how}: this cluster has no "
                                   "controlled shape variable to change")
            values = {v: float(C[cl.index(v)]) * factor for v in vars_}
            if which == "angle" and units[vars_[0]] == "rad":
                values = {v: math.copysign(min(abs(x), LINE_ANGLE), x) for v, x in values.items()}
            return self._setpoint(values, f"make the {noun} {cmd.how}: " + ", ".join(
                f"{spoken_name(v)} to {_fmt(x, units[v])}" for v, x in values.items()))
        if cmd.kind == "form":
            if "beta" not in cl.cluster_vars or not self._controlled("beta"):
                raise CommandError(f"form a {cmd.shape}: this cluster ({cl.name}) has no "
                                   "controlled opening angle beta to bend; expected a "
                                   "triangle3 or cross4 cluster")
            beta = float(C[cl.index("beta")])
            sign = 1.0 if beta >= 0 else -1.0
            if cmd.shape == "line":
                values = {"beta": sign * LINE_ANGLE}
                said = f"form a line: beta to {math.degrees(sign * LINE_ANGLE):.4g} degrees"
            else:
                values = {"beta": sign * TRIANGLE_ANGLE}
                if "p" in cl.cluster_vars and "q" in cl.cluster_vars and self._controlled("q"):
                    values["q"] = float(C[cl.index("p")])
                said = (f"form a triangle: beta to {math.degrees(sign * TRIANGLE_ANGLE):.4g} "
                        "degrees" + (", q equal to p" if "q" in values else ""))
            return self._setpoint(values, said)
        if cmd.kind == "follow":
            return Trajectory(type="trajectory", action="start"), \
                "follow the trajectory from its start"
        if cmd.kind in ("pause", "resume"):
            return Trajectory(type="trajectory", action=cmd.kind), f"{cmd.kind} the trajectory"
        raise CommandError(f"{cmd.kind}: nothing to confirm")

    # -- the flow -----------------------------------------------------------------------
    def command(self, client: int, text: str | list[str], source: str = "typed"
                ) -> dict[str, Any]:
        """Parse and plan a command from ``client``; return the reply for its page.

        ``stop`` latches the e-stop at once (from any page). ``yes``/``no`` answer the
        client's pending proposal. Anything else becomes a proposal awaiting ``confirm``.

        Raises
        ------
        CommandError or ValueError
            Unparsable, or refused (the message says why); nothing changed.
        """
        cl = self.station.cluster
        cmd = parse_command(text, cl)
        self.station.record_event("command", client=client, source=source, text=cmd.text)
        if cmd.kind == "stop":
            msg, readback = self.plan(cmd)
            self.pending.pop(client, None)
            self.station.handle(client, msg)
            return {"type": "command", "text": cmd.text, "source": source, "kind": "stop",
                    "readback": "stopped: emergency stop latched", "applied": True}
        if cmd.kind in ("yes", "no"):
            prop = self.pending.get(client)
            if prop is None:
                raise CommandError(f"{cmd.text}: no command is waiting for confirmation")
            return self.confirm(client, prop.id, accept=cmd.kind == "yes")
        msg, readback = self.plan(cmd)
        if client != self.station.controller:
            # A viewer gets the read-back (a check of the command) but nothing to confirm:
            # only the operator in control can apply it.
            return {"type": "command", "text": cmd.text, "source": source, "kind": cmd.kind,
                    "readback": readback, "applied": False, "preview": True,
                    "why": "this page is a viewer; take control to apply it"}
        prop = Proposal(next(self._ids), client, cmd, msg, readback, self.clock())
        self.pending[client] = prop
        return {"type": "command", "text": cmd.text, "source": source, "kind": cmd.kind,
                "readback": readback, "id": prop.id, "applied": False,
                "timeout": CONFIRM_TIMEOUT}

    def confirm(self, client: int, pid: int, accept: bool = True) -> dict[str, Any]:
        """Apply (or drop) ``client``'s proposal ``pid`` through the station.

        Raises
        ------
        CommandError or ValueError
            No such proposal (none, another one replaced it, or it expired), or the station
            refused it now (the message says why).
        """
        prop = self.pending.get(client)
        if prop is None or prop.id != pid:
            raise CommandError(f"confirm id: no command {pid} is waiting for confirmation "
                               "(it was replaced, expired or already answered)")
        del self.pending[client]
        if not accept:
            self.station.record_event("command_cancelled", client=client, text=prop.command.text)
            return {"type": "command", "text": prop.command.text, "id": pid, "applied": False,
                    "cancelled": True, "readback": "cancelled"}
        if self.clock() - prop.made > CONFIRM_TIMEOUT:
            raise CommandError(f"confirm id: command {pid} expired after "
                               f"{CONFIRM_TIMEOUT:g} s; say it again")
        self.station.record_event("command_confirmed", client=client, text=prop.command.text)
        self.station.handle(client, prop.message)
        return {"type": "command", "text": prop.command.text, "id": pid, "applied": True,
                "kind": prop.command.kind, "readback": "done: " + prop.readback}
