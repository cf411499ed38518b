"""``clusterspace listen``: speak commands to a running pilot station from a local microphone.

Audio comes from a local audio device (PortAudio through ``sounddevice``) or a WAV file played
in real time, is recognized here, offline, in a process of its own, with the station's own
recognizer (:class:`clusterspace.pilot.speech.SpeechRecognizer`: PocketSphinx constrained by
the cluster's JSGF command grammar), and each utterance heard is sent to the station as a spoken
command. The station reads it back; it is applied only when the operator confirms, by typing
``yes`` (or ``no``) in this terminal or by saying "confirm" (or "cancel"). "stop" latches the
station's e-stop at once, without confirmation, from here even when another page is in control.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from clusterspace.commands.voice import DEFAULT_URL

#: Samples per chunk handed to the recognizer (256 ms at 16 kHz, as the page sends).
CHUNK = 4096
#: Seconds between heartbeats to the station (its watchdog holds the robots without them).
HEARTBEAT_PERIOD = 0.1


def _say(*parts: Any) -> None:
    print(*parts, flush=True)


def read_wav(path: str) -> Any:
    """A WAV file's samples as mono 16-bit PCM at the recognizer's rate (16 kHz).

    Raises
    ------
    ValueError
        Not a 16-bit PCM WAV file (named).
    """
    import wave

    import numpy as np

    from clusterspace.pilot.speech import resample

    try:
        with wave.open(path) as w:
            if w.getsampwidth() != 2:
                raise ValueError(f"--wav {path}: expected 16-bit PCM samples, got "
                                 f"{8 * w.getsampwidth()}-bit")
            rate, channels = w.getframerate(), w.getnchannels()
            x = np.frombuffer(w.readframes(w.getnframes()), dtype="<i2")
    except (wave.Error, EOFError) as exc:
        raise ValueError(f"--wav {path}: expected a PCM WAV file ({exc})") from None
    if channels > 1:
        x = x.reshape(-1, channels).mean(axis=1)
    return resample(x, rate)


async def _wav_source(pcm: Any, put: Any) -> None:
    """Play 16 kHz samples into ``put(bytes)`` in real time, as a microphone would hear them."""
    import asyncio
    import time

    from clusterspace.pilot.speech import SAMPLE_RATE

    t0 = time.monotonic()
    for i in range(0, len(pcm), CHUNK):
        await asyncio.sleep(max(0.0, t0 + i / SAMPLE_RATE - time.monotonic()))
        put(pcm[i:i + CHUNK].tobytes())


def _open_device(device: str | None, put: Any) -> Any:
    """Start capturing from an audio device into ``put(bytes)`` (16 kHz 16-bit mono).

    The device is opened at 16 kHz when it can be (ALSA's plug layer converts); otherwise at
    its own rate, and each block is resampled.
    """
    import sounddevice as sd

    from clusterspace.pilot.speech import SAMPLE_RATE, resample

    dev: int | str | None = int(device) if device is not None and device.isdigit() else device
    try:
        info = sd.query_devices(dev, "input")
    except (ValueError, sd.PortAudioError) as exc:
        raise ValueError(f"--device {device}: expected an input device ({exc}); "
                         f"`python3 -m sounddevice` lists them") from None
    try:
        sd.check_input_settings(dev, channels=1, dtype="int16", samplerate=SAMPLE_RATE)
        rate = SAMPLE_RATE
    except (ValueError, sd.PortAudioError):
        rate = int(info["default_samplerate"])

    def callback(data: Any, frames: int, when: Any, status: Any) -> None:
        raw = bytes(data)
        if rate != SAMPLE_RATE:
            import numpy as np

            raw = resample(np.frombuffer(raw, dtype="<i2"), rate).tobytes()
        put(raw)

    stream = sd.RawInputStream(samplerate=rate, blocksize=CHUNK * rate // SAMPLE_RATE,
                               device=dev, channels=1, dtype="int16", callback=callback)
    stream.start()
    _say(f"listening on {info['name']} ({rate} Hz)")
    return stream


def recognizer_settings(acoustic_model: str) -> dict[str, Any]:
    """``SpeechRecognizer`` keyword arguments for ``--acoustic-model``.

    ``stock`` is PocketSphinx's English model with its defaults; ``adapted`` the bundled model
    adapted to espeak-ng speech with the settings measured for it (``ADAPTED_SETTINGS``); any
    other value is a directory of a model (e.g. one ``scripts/voice_adapt.py --recordings``
    adapted to the operator's own voice), used with those settings.
    """
    from clusterspace.pilot.speech import ADAPTED_SETTINGS

    if acoustic_model == "stock":
        return {}
    if acoustic_model == "adapted":
        return dict(ADAPTED_SETTINGS)
    return {**ADAPTED_SETTINGS, "acoustic_model": acoustic_model}


def _recognize(cluster_name: str, device: str | None, audio: Any, words: Any,
               max_backlog: int, acoustic_model: str = "stock") -> None:
    """The recognizer process: utterances heard to ``words``.

    Audio comes from the audio ``device`` (opened here) or, without one, as 16 kHz PCM chunks
    from ``audio``; ``None`` on ``audio`` ends it. PocketSphinx holds Python's interpreter lock
    while it loads its model and decodes, and a device's callback thread takes it for every
    block: in the command's own process both would starve its event loop (its heartbeats and
    the WebSocket pongs the station waits for); here they cannot. Chunks beyond
    ``max_backlog`` waiting to be decoded are dropped and counted (as the station's own
    recognizer does): a recognizer that fell behind must not hear a "stop" minutes late.
    """
    import queue
    import threading

    import clusterspace as cs
    from clusterspace.pilot.speech import SpeechRecognizer

    chunks: queue.Queue[bytes | None] = queue.Queue(maxsize=max_backlog)
    dropped = 0

    def put(data: bytes | None) -> None:
        nonlocal dropped
        try:
            chunks.put_nowait(data)
        except queue.Full:
            dropped += 1

    def relay() -> None:  # the parent's chunks, and its end of stream
        while True:
            data = audio.get()
            if data is None:
                chunks.put(None)
                return
            put(data)

    stream = None
    try:
        rec = SpeechRecognizer(cs.cluster(cluster_name), **recognizer_settings(acoustic_model))
        if device is not None:
            stream = _open_device(None if device == "" else device, put)
    except (ValueError, OSError) as exc:
        words.put(("error", str(exc)))
        return
    threading.Thread(target=relay, daemon=True).start()
    words.put(("ready", None))
    while True:
        data = chunks.get()
        for w in rec.flush() if data is None else rec.feed(data):
            words.put(("heard", w))
        if data is None:
            break
    if stream is not None:
        stream.stop()
        stream.close()
    words.put(("done", dropped))


class _Recognizer:
    """:func:`_recognize` in a child process; ``heard(words)`` per utterance and ``failed(
    message)`` if it cannot start, called on a thread of this process."""

    def __init__(self, cluster_name: str, device: str | None, heard: Any, failed: Any,
                 max_backlog: int = 64, acoustic_model: str = "stock") -> None:
        import multiprocessing
        import threading

        ctx = multiprocessing.get_context("spawn")
        self._audio = ctx.Queue()
        self._words = ctx.Queue()
        self._proc = ctx.Process(target=_recognize, daemon=True, args=(
            cluster_name, device, self._audio, self._words, max_backlog, acoustic_model))
        self._proc.start()
        self._heard, self._failed = heard, failed
        self._thread = threading.Thread(target=self._relay, daemon=True)
        self._thread.start()

    def _relay(self) -> None:
        while True:
            kind, value = self._words.get()
            if kind == "heard":
                self._heard(value)
            elif kind == "error":
                self._failed(value)
                return
            elif kind == "done":
                return

    def feed(self, data: bytes) -> None:
        """Queue a chunk of 16 kHz 16-bit PCM (never waits)."""
        self._audio.put(bytes(data))

    def close(self) -> None:
        """End the stream (audio still queued is decoded) and the process."""
        self._audio.put(None)
        self._thread.join(10.0)
        self._proc.join(5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(5.0)


async def _listen(args: argparse.Namespace) -> int:
    import asyncio
    import threading
    from urllib.parse import parse_qs, urlsplit

    import aiohttp

    import clusterspace as cs

    url = args.station
    parts = urlsplit(url if "://" in url else "http://" + url)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        print(f"clusterspace listen: error: --station: expected http://HOST:PORT/, got {url!r}",
              file=sys.stderr)
        return 2
    pcm = None
    if args.wav is not None:
        try:
            pcm = read_wav(args.wav)  # before connecting: nothing slow while connected
        except (OSError, ValueError) as exc:
            print(f"clusterspace listen: error: {exc}", file=sys.stderr)
            return 2
    token = parse_qs(parts.query).get("token", [None])[0]
    ws_url = ("wss" if parts.scheme == "https" else "ws") + f"://{parts.netloc}/ws"
    loop = asyncio.get_running_loop()
    events: asyncio.Queue[tuple[str, Any]] = asyncio.Queue()

    def post(kind: str, value: Any = None) -> None:  # from any thread
        loop.call_soon_threadsafe(events.put_nowait, (kind, value))

    def read_stdin() -> None:
        for line in sys.stdin:
            post("typed", line.strip())
        post("stdin_closed")

    try:
        async with aiohttp.ClientSession() as session, session.ws_connect(
                ws_url, params={"token": token} if token else None,
                headers={"Origin": f"{parts.scheme}://{parts.netloc}"}, heartbeat=1.0) as ws:
            async def receive() -> None:
                # Reading all the time: aiohttp answers the station's pings only while read.
                async for frame in ws:
                    if frame.type == aiohttp.WSMsgType.TEXT:
                        post("station", frame.json())
                post("closed")

            tasks = [asyncio.create_task(receive())]
            init: dict = {}
            while init.get("type") != "init":
                kind, msg = await asyncio.wait_for(events.get(), 30.0)
                if kind == "closed":
                    raise ConnectionError("the station closed the connection")
                init = msg if kind == "station" else {}
            try:
                # Off the event loop: it must keep answering the station's pings.
                cluster = await asyncio.to_thread(cs.cluster, init["cluster"])
            except (KeyError, ValueError) as exc:
                print(f"clusterspace listen: error: the station's cluster "
                      f"{init.get('cluster')!r} has no grammar here: {exc}", file=sys.stderr)
                tasks[0].cancel()
                return 2
            _say(f"{init['scenario']} ({init['cluster']}): say a command; 'stop' is the e-stop")
            if args.take_control:
                await ws.send_json({"type": "take_control"})
            recognizer = _Recognizer(
                cluster.name, None if args.wav is not None else (args.device or ""),
                lambda words: post("heard", words), lambda message: post("failed", message),
                acoustic_model=args.acoustic_model)

            async def heartbeat() -> None:
                seq = 0
                while True:
                    await ws.send_json({"type": "heartbeat", "seq": seq, "t": 0.0,
                                        "visible": True})
                    seq += 1
                    await asyncio.sleep(HEARTBEAT_PERIOD)

            tasks.append(asyncio.create_task(heartbeat()))
            if args.wav is not None:
                async def play() -> None:
                    await _wav_source(pcm, recognizer.feed)
                    post("audio_ended")
                tasks.append(asyncio.create_task(play()))
            threading.Thread(target=read_stdin, daemon=True).start()
            pending: int | None = None
            estop = False
            quit_at: float | None = None
            code = 0
            try:
                while True:
                    timeout = None if quit_at is None else max(0.0, quit_at - loop.time())
                    try:
                        kind, value = await asyncio.wait_for(events.get(), timeout)
                    except TimeoutError:
                        _say("the recording ended")
                        break
                    if kind == "heard":
                        _say(f"heard: {value}")
                        await ws.send_json({"type": "command", "text": value,
                                            "source": "spoken"})
                    elif kind == "typed":
                        if value.lower() in ("quit", "exit"):
                            break
                        if value.lower() in ("y", "yes", "n", "no") and pending is not None:
                            await ws.send_json({"type": "confirm", "id": pending,
                                                "accept": value.lower().startswith("y")})
                        elif value:
                            await ws.send_json({"type": "command", "text": value,
                                                "source": "typed"})
                    elif kind == "audio_ended":
                        quit_at = loop.time() + args.wait
                    elif kind == "failed":
                        print(f"clusterspace listen: error: {value}", file=sys.stderr)
                        code = 2
                        break
                    elif kind == "closed":
                        print("clusterspace listen: the station closed the connection",
                              file=sys.stderr)
                        code = 2
                        break
                    elif kind == "station":
                        m = value
                        t = m.get("type")
                        if t == "command":
                            if m.get("applied") or m.get("cancelled") or m.get("preview"):
                                pending = None if m.get("id") == pending else pending
                                note = ("  (not applied: take control to apply; "
                                        "--take-control)" if m.get("preview") else "")
                                _say(f"{m['readback']}{note}")
                            else:
                                pending = m.get("id")
                                _say(f"read back: {m['readback']}")
                                _say("  confirm? type yes or no, or say confirm or cancel")
                        elif t == "error" and m.get("of") in ("command", "confirm", "take_control",
                                                             None):
                            _say(f"refused: {m.get('message')}")
                        elif t == "ack" and m.get("of") == "take_control":
                            _say("in control")
                        elif t == "state" and bool(m.get("estop")) != estop:
                            estop = bool(m.get("estop"))
                            _say("emergency stop latched" if estop else "e-stop reset")
            finally:
                for task in tasks:
                    task.cancel()
                await asyncio.to_thread(recognizer.close)
            if args.take_control:
                _say("leaving control: the station holds the robots")
            return code
    except (aiohttp.ClientError, ConnectionError, OSError, TimeoutError) as exc:
        print(f"clusterspace listen: error: cannot talk to the station at {url}: {exc}",
              file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"clusterspace listen: error: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    import asyncio
    import importlib.util

    if importlib.util.find_spec("pocketsphinx") is None:
        print("clusterspace listen: error: speech recognition needs PocketSphinx (pip install "
              "'clusterspace[voice]')", file=sys.stderr)
        return 2
    try:
        return asyncio.run(_listen(args))
    except KeyboardInterrupt:
        return 130


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``listen`` subcommand."""
    p = sub.add_parser(
        "listen",
        help="speak commands to a running pilot station from a local microphone or a WAV file",
        description=(
            "Recognize spoken commands (docs/voice.md) offline from a local audio device or a "
            "WAV file and send them to a running pilot station. Each command is read back and "
            "applied only when confirmed: type yes or no here, or say confirm or cancel. "
            "'stop' latches the e-stop at once. Other typed lines are sent as typed commands; "
            "'quit' ends. Leaving control holds the robots."),
    )
    p.add_argument("--station", default=DEFAULT_URL,
                   help=f"the station's URL as `clusterspace pilot` printed it (default "
                        f"{DEFAULT_URL}; include ?token=... if it has one)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--device", default=None,
                     help="input device number or name (`python3 -m sounddevice` lists them; "
                          "default: the system's default input)")
    src.add_argument("--wav", default=None,
                     help="play this WAV file (16-bit PCM) in real time instead of a device")
    p.add_argument("--take-control", action="store_true",
                   help="take control of the station so confirmed commands are applied "
                        "(without it, commands are only checked; 'stop' works either way)")
    p.add_argument("--wait", type=float, default=10.0,
                   help="with --wav: seconds to keep listening after the file ends (default 10)")
    p.add_argument("--acoustic-model", default="stock",
                   help="stock (PocketSphinx's English model, the default), adapted (adapted to "
                        "espeak-ng's synthetic voices: docs/voice.md) or a model directory, "
                        "e.g. one adapted to your voice by scripts/voice_adapt.py --recordings")
    p.set_defaults(func=_run)
