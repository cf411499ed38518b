"""``clusterspace pilot``: serve the pilot station for a scenario."""

from __future__ import annotations

import argparse
from typing import Any

from clusterspace.arguments import port

DEFAULT_SCENARIO = "paper-fig7"


def _pilot(args: argparse.Namespace) -> int:
    import asyncio
    import contextlib
    import sys

    from clusterspace.pilot.audit import default_out_dir
    from clusterspace.pilot.live import live_session
    from clusterspace.pilot.server import PilotServer, is_loopback
    from clusterspace.results.folder import check_output
    from clusterspace.sim import build_session

    out = args.out if args.out is not None else default_out_dir(args.scenario)
    try:
        # Refuse a bad scenario or output folder before anything is written or started; the
        # station creates the folder when it starts.
        check_output(out, False, label="--out")
        limits = pilot_limits(args.limit)
        recognizer = pilot_recognizer(args.acoustic_model)
        live = live_session(build_session(args.scenario))
    except (ValueError, OSError) as exc:
        print(f"clusterspace pilot: error: {exc}", file=sys.stderr)
        return 2
    server = PilotServer(live, host=args.host, port=args.port, token=args.token,
                         speed=args.speed, out=out, foxglove=args.foxglove, limits=limits,
                         recognizer=recognizer)

    async def main() -> None:
        import signal

        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        with contextlib.suppress(NotImplementedError, RuntimeError):
            # SIGTERM stops the station as cleanly as Ctrl-C: robots held, plant closed.
            loop.add_signal_handler(signal.SIGTERM, stop.set)
        url = await server.start()
        print(f"clusterspace pilot: {live.name} ({live.cluster.name}, {live.cluster.n} robots, "
              f"{1.0 / live.dt:g} Hz servo)", flush=True)
        if not is_loopback(args.host):
            print(f"bound to {args.host}: every request needs the token "
                  f"{'given' if args.token else 'generated'} below", flush=True)
            print(f"token: {server.token}", flush=True)
        print(f"open {url}", flush=True)
        if args.host in ("0.0.0.0", "::"):
            q = url[url.index("?"):] if "?" in url else ""
            print(f"from another machine: http://<this machine's address>:{server.port}/{q}",
                  flush=True)
        print(f"port: {server.port}", flush=True)
        print(f"recording to {out}", flush=True)
        if server.live_view is not None:
            print(f"foxglove: {server.live_view.url} (Foxglove: Open connection)", flush=True)
        try:
            await stop.wait()
        finally:
            await server.close()
            print(f"pilot station stopped; robots held; audit trail in {out}", flush=True)

    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(main())
    return 0


def _limit_names() -> list[str]:
    from dataclasses import fields

    from clusterspace.pilot.motion import PilotLimits

    return [f.name for f in fields(PilotLimits)]


def pilot_limits(items: list[str]) -> Any:
    """:class:`~clusterspace.pilot.motion.PilotLimits` from ``NAME=VALUE`` strings.

    Parameters
    ----------
    items : list of str
        Each ``NAME=VALUE``: a field of ``PilotLimits`` and a number (``none`` for
        ``min_separation``'s scenario default).

    Returns
    -------
    PilotLimits
        The defaults with those fields changed (checked by ``PilotLimits`` itself).

    Raises
    ------
    ValueError
        An item that is not ``NAME=VALUE``, an unknown name or a value that is not a number,
        naming ``--limit`` and the item; or a value ``PilotLimits`` refuses.

    Examples
    --------
    >>> pilot_limits(["min_altitude=-30", "speed=0.3"]).min_altitude
    -30.0
    """
    from dataclasses import replace

    from clusterspace.pilot.motion import PilotLimits

    names = _limit_names()
    changes: dict[str, float | None] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"--limit {item!r}: expected NAME=VALUE, e.g. min_altitude=-30")
        if name not in names:
            raise ValueError(f"--limit {item!r}: unknown limit {name!r}; expected one of "
                             + ", ".join(names))
        if name == "min_separation" and text.strip().lower() == "none":
            changes[name] = None
            continue
        try:
            changes[name] = float(text)
        except ValueError:
            raise ValueError(f"--limit {item!r}: expected a number for {name}, got "
                             f"{text!r}") from None
    try:
        return replace(PilotLimits(), **changes)
    except ValueError as exc:
        raise ValueError(f"--limit: {exc}") from None


def pilot_recognizer(acoustic_model: str) -> dict[str, Any]:
    """The pages' speech-recognizer settings for ``--acoustic-model`` (``stock``, ``adapted``
    or a model directory: :func:`clusterspace.commands.listen.recognizer_settings`); a
    directory is checked here, so a bad one is refused before the station starts rather than
    when a page first turns its microphone on.

    Raises
    ------
    ValueError
        A directory that is not an acoustic model (the missing files named).
    """
    from clusterspace.commands.listen import recognizer_settings

    settings = recognizer_settings(acoustic_model)
    if "acoustic_model" in settings:
        from clusterspace.pilot.speech import acoustic_model_options

        try:
            acoustic_model_options(settings["acoustic_model"])
        except ImportError as exc:
            raise ValueError("--acoustic-model: speech recognition needs PocketSphinx (pip "
                             "install 'clusterspace[voice]')") from exc
        except ValueError as exc:
            raise ValueError(f"--acoustic-model: {exc}") from exc
    return settings


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``pilot`` subcommand."""
    p = sub.add_parser(
        "pilot",
        help="drive and watch a cluster live from a browser (gamepad or keyboard)",
        description=(
            "Start the pilot station: a local web server running SCENARIO's cluster live (the "
            "same loop and controller as `clusterspace run`, on the built-in simulator) and a "
            "page to watch it and drive it: cluster-velocity piloting with a gamepad or the "
            "keyboard, setpoint editing, the scenario's trajectory with pause and resume, and an "
            "e-stop. Prints the page's URL. Stop with Ctrl-C."
        ),
        epilog=(
            "One page at a time drives: press Take control on it (the others are viewers). "
            "Keys on the page: hold Space (gamepad: LB or RB) to move; W/A/S/D or arrows "
            "translate (up is north), Q/E turn left/right, R/F grow/shrink; 3-D clusters (a side "
            "view beside the map) also T/G (or PgUp/PgDn) climb/descend, I/K pitch nose "
            "down/up, J/L roll left/right. Gamepad: left stick translates, right stick turns "
            "(and climbs in 3-D), RT/LT grow/shrink, D-pad pitches and rolls in 3-D "
            "(docs/pilot-safety.md has the full mapping). Esc is the e-stop "
            "(any page); after Reset nothing moves until you start again. "
            "Security: only 127.0.0.1 by default; any other --host needs a token (given with "
            "--token or generated and printed), checked on every request."
        ),
    )
    p.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO, metavar="SCENARIO",
                   help=f"bundled scenario name or TOML file (default: {DEFAULT_SCENARIO})")
    p.add_argument("--host", default="127.0.0.1", metavar="H",
                   help="address to bind (default: 127.0.0.1); a non-loopback address requires "
                        "a token")
    p.add_argument("--port", type=port, default=8765, metavar="P",
                   help="TCP port (default: 8765; 0 picks a free port and prints it)")
    p.add_argument("--token", default=None, metavar="T",
                   help="access token required on every HTTP and WebSocket request (at least 8 "
                        "characters); generated and printed when --host is not loopback and "
                        "none is given")
    p.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="simulated seconds per wall-clock second (default: 1, real time)")
    p.add_argument("--foxglove", type=port, default=None, metavar="PORT",
                   help="also stream the cluster live to Foxglove on ws://127.0.0.1:PORT "
                        "(loopback only; 0 picks a free port)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="folder for the session's audit trail (events.jsonl, log.mcap); must be "
                        "new or empty (default: a fresh out/pilot/<UTC time>-<scenario>/)")
    p.add_argument("--limit", action="append", default=[], metavar="NAME=VALUE",
                   help="change one of the station's piloting limits (repeatable), in SI units "
                        "with angles in rad, e.g. --limit min_altitude=-30 for robots under "
                        "water or --limit speed=0.3; the names are PilotLimits' fields "
                        "(docs/pilot-safety.md)")
    p.add_argument("--acoustic-model", default="stock", metavar="MODEL",
                   help="the speech recognizer's model for spoken commands: stock "
                        "(PocketSphinx's English model, the default), adapted (adapted to "
                        "espeak-ng's synthetic voices: docs/voice.md) or a model directory, "
                        "e.g. one adapted to your voice by scripts/voice_adapt.py --recordings")
    p.set_defaults(func=_pilot)
