"""Typed and spoken commands for the pilot station: the language, the recognizer, the page.

The parser is checked on many phrasings and on bad input; the JSGF grammar rendered from the
same grammar is loaded into PocketSphinx; a few utterances synthesized offline with espeak-ng
are recognized through the same streaming path the station uses (the full set, with voices,
speeds and noise levels, lives in benchmarks/voice_accuracy.py); typed commands drive a running
station over its WebSocket and through ``clusterspace say``; and in a real Chromium with a fake
microphone playing a synthesized WAV file, a spoken command is read back, confirmed and obeyed,
and a spoken "stop" latches the e-stop without confirmation.
"""

from __future__ import annotations

import asyncio
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import clusterspace as cs
from clusterspace.pilot.language import (
    CommandError,
    jsgf_grammar,
    normalize,
    number_words,
    parse_command,
    spoken_name,
    words_to_number,
)
from pilot_helpers import CHROMIUM, CHROMIUM_ARGS, running_server, samples, var, wait_until

ROOT = Path(__file__).resolve().parents[1]
TRIANGLE = cs.cluster("triangle3")
LINE = cs.cluster("line2")
#: Deadline (s) for the station or the page to react; for the cluster to get somewhere.
SOON = 30.0
FAR = 90.0

needs_speech = pytest.mark.skipif(
    shutil.which("espeak-ng") is None, reason="espeak-ng is not installed (scripts/test "
    "installs it)")


# ---------------------------------------------------------------------------- the language
@pytest.mark.parametrize("text, kind, fields", [
    ("move north five meters", "move", {"dir": "north", "number": 5.0, "unit": "m"}),
    ("Move North 5 m", "move", {"dir": "north", "number": 5.0, "unit": "m"}),
    ("go east 2.5m", "move", {"dir": "east", "number": 2.5}),
    ("move the cluster forward twelve", "move", {"dir": "forward", "number": 12.0, "unit": None}),
    ("go back one hundred and five metres", "move", {"dir": "back", "number": 105.0}),
    ("turn to heading ninety", "turn_to", {"number": 90.0}),
    ("turn to 45°", "turn_to", {"number": 45.0, "unit": "deg"}),
    ("turn left thirty degrees", "turn_by", {"dir": "left", "number": 30.0}),
    ("turn right 7.5 deg", "turn_by", {"dir": "right", "number": 7.5}),
    ("stretch p to twelve", "set", {"var": "p", "number": 12.0}),
    ("stretch p twelve", "set", {"var": "p", "number": 12.0}),
    ("turn heading ninety", "turn_to", {"number": 90.0}),
    ("form line", "form", {"shape": "line"}),
    ("set the q to eight point two five meters", "set", {"var": "q", "number": 8.25}),
    ("set beta to -60", "set", {"var": "beta", "number": -60.0}),
    ("change heading to minus ninety degrees", "set", {"var": "thc", "number": -90.0}),
    ("set phi two to 10", "set", {"var": "phi2", "number": 10.0}),
    ("make the triangle wider", "resize", {"noun": "triangle", "how": "wider"}),
    ("make the cluster smaller", "resize", {"noun": "cluster", "how": "smaller"}),
    ("form a line", "form", {"shape": "line"}),
    ("form a triangle", "form", {"shape": "triangle"}),
    ("follow the circle", "follow", {}),
    ("hold", "hold", {}),
    ("hold position", "hold", {}),
    ("stop", "stop", {}),
    ("STOP!", "stop", {}),
    ("e-stop", "stop", {}),
    ("emergency stop", "stop", {}),
    ("pause", "pause", {}),
    ("resume", "resume", {}),
    ("yes", "yes", {}),
    ("cancel", "no", {}),
])
def test_phrasings_parse_to_the_command_meant(text, kind, fields):
    cmd = parse_command(text, TRIANGLE)
    assert cmd.kind == kind
    for name, value in fields.items():
        assert getattr(cmd, name) == value, (name, cmd)


def test_variables_come_from_the_cluster_itself():
    assert parse_command("stretch d to four", LINE).var == "d"
    with pytest.raises(CommandError, match=r"expected a cluster variable \('x', 'y', "
                                           r"'heading', 'phi one', 'phi two', 'd'\), got 'p'"):
        parse_command("stretch p to twelve", LINE)
    with pytest.raises(CommandError, match="got 'd'"):
        parse_command("stretch d to four", TRIANGLE)
    assert spoken_name("phi3") == "phi three" and spoken_name("xc") == "x"


@pytest.mark.parametrize("text, message", [
    ("", "empty; expected a command"),
    ("fly north five meters", "at the start: expected a command .*got 'fly'"),
    ("move up five", r"after 'move': expected a direction \(.*north.*\).*got 'up'"),
    ("move north fiv meters", "after 'move north': expected a number, got 'fiv'"),
    ("move north five degrees", "expected 'meter' or 'meters' or 'metre' or 'metres', got "
                                "'degrees'"),
    ("turn to", "after 'turn to': expected a number or 'heading', got nothing more"),
    ("stretch p by twelve", "after 'stretch p': expected a number or 'to', got 'by'"),
    ("set p to 1000", "number '1000': expected a number between -999 and 999"),
    ("make the triangle taller", "expected .*'wider'.*got 'taller'"),
    ("stop now", "after 'stop': expected the end of the command, got 'now'"),
])
def test_bad_input_says_where_and_what_was_expected(text, message):
    with pytest.raises(CommandError, match=message):
        parse_command(text, TRIANGLE)


def test_numbers_round_trip_through_words():
    for x in (0, 3, 10, 13, 20, 47, 99, 100, 101, 110, 999, -0.5, 2.25, -120.75):
        assert words_to_number(number_words(x)) == pytest.approx(x)
    assert normalize("Go North 2.5m!") == ["go", "north", "two", "point", "five", "meters"]


# ---------------------------------------------------------------------------- the recognizer
def test_the_jsgf_grammar_is_accepted_by_pocketsphinx_with_every_word_known():
    from clusterspace.pilot.speech import SpeechRecognizer

    for cl in (TRIANGLE, LINE, cs.cluster("line3")):
        rec = SpeechRecognizer(cl)
        assert rec.grammar == jsgf_grammar(cl)  # nothing was left out for this cluster
        assert rec.decoder.current_search() == "command"
        body = re.sub(r"<[a-z0-9_]+>", " ", rec.grammar.split("public", 1)[1])
        words = set(re.findall(r"[a-z]+", body))
        unknown = [w for w in words if rec.decoder.lookup_word(w) is None]
        assert unknown == [], unknown
    assert "<variable> = (x | y | heading | phi one | phi two | d);" in jsgf_grammar(LINE)



def test_espeak_pronunciations_are_added_as_alternates_only_when_asked():
    from clusterspace.pilot.speech import (
        DECODER_OPTIONS,
        ESPEAK_VARIANT_OPTIONS,
        PRONUNCIATIONS,
        SpeechRecognizer,
        load_pronunciations,
    )

    extra = load_pronunciations()
    # British espeak-ng voices drop the r after a vowel: CMUdict alone lacks these.
    assert "M IY T AH Z" in extra["meters"]
    assert "F AO" in extra["four"]
    assert all(not line.strip() or line.startswith("#") or len(line.split()) >= 2
               for line in PRONUNCIATIONS.read_text().splitlines())
    rec = SpeechRecognizer(TRIANGLE, options=ESPEAK_VARIANT_OPTIONS, pronunciations=extra)
    assert rec.decoder.lookup_word("meters") == "M IY T ER Z"  # CMUdict's own stays first
    alternates = {rec.decoder.lookup_word(f"meters({10 + i})")
                  for i in range(len(extra["meters"]))}
    assert alternates == set(extra["meters"])
    assert rec.decoder.config["dither"] is True
    plain = SpeechRecognizer(TRIANGLE)  # the default: CMUdict alone, PocketSphinx's front end
    assert plain.decoder.lookup_word("meters(10)") is None
    assert plain.decoder.config["dither"] is False
    assert "dither" not in DECODER_OPTIONS
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from voice_pronunciations import cmu_phones  # the script that wrote the file

    assert cmu_phones("nˈaɪnti") == "N AY N T IY"
    assert cmu_phones("mˈiːtəz") == "M IY T AH Z"
    with pytest.raises(ValueError, match="no CMU phone for '§'"):
        cmu_phones("nˈaɪ§ti")


@pytest.fixture(scope="module")
def recognizer():
    from clusterspace.pilot.speech import SpeechRecognizer

    return SpeechRecognizer(TRIANGLE)


def _same(heard: list[str], text: str) -> bool:
    want = parse_command(text, TRIANGLE)
    if len(heard) != 1:
        return False
    got = parse_command(heard[0], TRIANGLE)
    return (got.kind, got.number, got.var, got.dir, got.noun, got.how, got.shape) == (
        want.kind, want.number, want.var, want.dir, want.noun, want.how, want.shape)


@needs_speech
@pytest.mark.parametrize("text", ["move north five meters", "turn to heading ninety",
                                  "stretch p to twelve", "make the triangle wider", "stop"])
def test_synthesized_commands_are_recognized_through_the_streaming_path(recognizer, text):
    from clusterspace.pilot.speech import synthesize

    heard = recognizer.transcribe(synthesize(text, "en-us", 160))
    assert _same(heard, text), heard


@needs_speech
def test_stop_is_heard_from_every_voice_and_noise_alone_is_no_stop(recognizer):
    # In noise, stop recall falls well short (benchmarks/voice_accuracy.py, docs/voice.md):
    # this checks what holds today, clean speech and noise alone.
    from clusterspace.pilot.speech import synthesize

    missed = []
    for voice, speed in (("en-us", 150), ("en+f3", 180), ("en-us+m3", 200)):
        for text in ("stop", "emergency stop"):
            heard = recognizer.transcribe(synthesize(text, voice, speed))
            # Only whole commands come out of the recognizer: every one parses.
            if not any(parse_command(h, TRIANGLE).kind == "stop" for h in heard):
                missed.append((voice, speed, text, heard))
    assert missed == []
    rng = np.random.default_rng(7)
    noise = np.clip(rng.normal(0, 600, 3 * 16000), -32768, 32767).astype(np.int16)
    heard = recognizer.transcribe(noise)
    assert not any(parse_command(h, TRIANGLE).kind == "stop" for h in heard), heard


def test_spectral_subtraction_takes_out_stationary_noise_and_leaves_clean_audio_alone():
    from clusterspace.pilot.speech import add_noise, spectral_subtraction

    t = np.arange(3 * 16000) / 16000
    tone = np.where((t > 1.0) & (t < 2.0), 8000 * np.sin(2 * np.pi * 440 * t), 0.0)
    clean = tone.astype(np.int16)
    assert np.max(np.abs(spectral_subtraction(clean).astype(float) - clean)) < 50
    noisy = add_noise(clean, 5.0, np.random.default_rng(3))
    out = spectral_subtraction(noisy).astype(float)
    pause = (t < 0.9) | (t > 2.1)
    # The noise in the pauses falls by more than 5 dB; the tone keeps most of its power.
    assert np.mean(out[pause] ** 2) < 0.3 * np.mean(noisy[pause].astype(float) ** 2)
    assert np.mean(out[~pause] ** 2) > 0.5 * np.mean(tone[~pause] ** 2)


# ---------------------------------------------------------------------------- typed commands
async def _ws_session(url: str, script):
    import aiohttp

    async with aiohttp.ClientSession() as s, s.ws_connect(
            url.replace("http", "ws", 1).split("?")[0] + "ws",
            headers={"Origin": url.split("?")[0].rstrip("/")}) as ws:
        async def reply(*kinds):
            while True:
                m = await asyncio.wait_for(ws.receive_json(), SOON)
                if m["type"] in kinds:
                    return m
        await reply("init")
        return await script(ws, reply)


@pytest.fixture(scope="module")
def station():
    with running_server(heartbeat_timeout=60.0) as server:
        yield server


def test_typed_commands_are_read_back_validated_and_applied_only_on_confirmation(station):
    cl = station.station.cluster
    yc = cl.index("yc")

    async def script(ws, reply):
        out = {}
        await ws.send_json({"type": "command", "text": "move north 5 m"})
        out["viewer"] = await reply("command", "error")
        await ws.send_json({"type": "take_control"})
        await reply("ack")
        before = samples(station)[-1].C_des[yc]
        await ws.send_json({"type": "command", "text": "move north five meters"})
        out["proposal"] = prop = await reply("command", "error")
        await asyncio.sleep(0.5)  # nothing happens before the operator confirms
        out["unchanged"] = samples(station)[-1].C_des[yc] == before
        await ws.send_json({"type": "confirm", "id": prop["id"] + 7})
        out["wrong_id"] = await reply("command", "error")
        await ws.send_json({"type": "confirm", "id": prop["id"]})
        out["applied"] = await reply("command", "error")
        out["target"] = before + 5.0
        # the setpoint lands on the station's next tick: wait for a tick that shows it
        deadline = time.monotonic() + 30.0
        while (samples(station)[-1].C_des[yc] != pytest.approx(out["target"])
               and time.monotonic() < deadline):
            await asyncio.sleep(0.05)
        out["desired"] = samples(station)[-1].C_des[yc]
        await ws.send_json({"type": "command", "text": "set p to 500"})
        out["too_big"] = await reply("command", "error")
        await ws.send_json({"type": "command", "text": "stretch zz to 5"})
        out["unknown"] = await reply("command", "error")
        await ws.send_json({"type": "command", "text": "form a line"})
        form = await reply("command", "error")
        await ws.send_json({"type": "confirm", "id": form["id"], "accept": False})
        out["cancelled"] = await reply("command", "error")
        await ws.send_json({"type": "command", "text": "bogus", "extra": 1})
        out["extra_field"] = await reply("command", "error")
        await ws.send_json({"type": "command", "text": "stop"})
        out["stop"] = await reply("command", "error")
        return out

    out = asyncio.run(_ws_session(station.url, script))
    assert out["viewer"]["preview"] and "take control" in out["viewer"]["why"]
    prop = out["proposal"]
    assert prop["type"] == "command" and not prop["applied"] and prop["id"] >= 1
    assert prop["readback"].startswith("move north 5 meters, to x ")
    assert out["unchanged"]
    assert out["wrong_id"]["type"] == "error" and "no command" in out["wrong_id"]["message"]
    assert out["applied"]["applied"] and out["applied"]["readback"].startswith("done: move")
    assert out["desired"] == pytest.approx(out["target"])
    # Refused by the station's own setpoint check, named.
    assert out["too_big"]["type"] == "error" and "setpoint p" in out["too_big"]["message"]
    assert "expected a cluster variable" in out["unknown"]["message"]
    assert out["cancelled"]["cancelled"]
    assert out["extra_field"]["type"] == "error" and "extra" in out["extra_field"]["message"]
    assert out["stop"]["applied"] and out["stop"]["kind"] == "stop"
    assert station.call(lambda: station.station.estop)
    kinds = [e["kind"] for e in station.call(lambda: list(station.station.events))]
    assert "command_confirmed" in kinds and "estop" in kinds


def test_say_checks_a_command_against_a_running_station_and_stop_latches(tmp_path):
    with running_server(heartbeat_timeout=60.0) as server:
        env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}

        def say(*args):
            return subprocess.run([sys.executable, "-m", "clusterspace", "say", *args,
                                   "--url", server.url], capture_output=True, text=True,
                                  env=env, timeout=120)

        ok = say("stretch p to twelve")
        assert ok.returncode == 0, ok.stderr
        assert "paper-fig7 (triangle3): set p to 12 meters" in ok.stdout
        assert "not applied" in ok.stdout
        bad = say("stretch p to 500")
        assert bad.returncode == 1 and "setpoint p" in bad.stderr
        garbled = say("stretch p by twelve")
        assert garbled.returncode == 1 and "expected a number or 'to', got 'by'" in garbled.stderr
        assert not server.call(lambda: server.station.estop)
        applied = say("stretch p to twelve", "--take-control", "--wait", "3")
        assert applied.returncode == 0, applied.stderr
        assert "done: set p to 12 meters" in applied.stdout
        assert "leaving control: the station holds the robots" in applied.stdout
        p = server.station.cluster.index("p")
        assert samples(server)[-1].C_des[p] == pytest.approx(12.0)
        stop = say("stop")
        assert stop.returncode == 0 and "emergency stop latched" in stop.stdout
        assert server.call(lambda: server.station.estop)
    nowhere = subprocess.run([sys.executable, "-m", "clusterspace", "say", "hold", "--url",
                              "http://127.0.0.1:9/"], capture_output=True, text=True,
                             env=env, timeout=60)
    assert nowhere.returncode == 2 and "cannot talk to the station" in nowhere.stderr


# ---------------------------------------------------------------------------- the page, by voice
def _voice_browser(wav: Path):
    from playwright.sync_api import sync_playwright

    args = [*CHROMIUM_ARGS, "--use-fake-ui-for-media-stream", "--use-fake-device-for-media-stream",
            f"--use-file-for-fake-audio-capture={wav}",
            "--autoplay-policy=no-user-gesture-required"]
    pw = sync_playwright().start()
    return pw, pw.chromium.launch(executable_path=CHROMIUM, args=args, headless=True)


def _open(browser, url):
    page = browser.new_page(viewport={"width": 1280, "height": 900}, bypass_csp=True)
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.wait_for_function("window.__pilot && window.__pilot.init && window.__voice",
                           timeout=SOON * 1000)
    page.click("#take-control")
    page.wait_for_function("window.__pilot.inControl", timeout=SOON * 1000)
    return page, errors


def _wav(tmp_path: Path, text: str) -> Path:
    from clusterspace.pilot.speech import synthesize, write_wav

    # Silence after the words: Chromium loops the file, and the endpointer needs a pause.
    path = tmp_path / (text.replace(" ", "_") + ".wav")
    write_wav(path, np.concatenate([synthesize(text, "en-us", 160, pad=0.6),
                                    np.zeros(16000, np.int16)]))
    return path


@needs_speech
def test_a_spoken_command_is_read_back_confirmed_and_obeyed_in_the_browser(tmp_path):
    wav = _wav(tmp_path, "move north five meters")
    with running_server(heartbeat_timeout=3.0) as server:
        pw, browser = _voice_browser(wav)
        try:
            page, errors = _open(browser, server.url)
            y0 = var(server, "yc")
            expected = "window.__voice.pending && " \
                       "window.__voice.pending.readback.startsWith('move north 5 meters')"
            for _ in range(3):
                # The fake microphone loops the file: the station hears the command again and
                # again, each one replacing the proposal; a misheard one is read back as what
                # it was heard as, and the operator waits for the right one before confirming.
                page.click("#voice-listen")
                page.wait_for_function("window.__voice.listening && window.__voice.chunks > 0",
                                       timeout=SOON * 1000)
                page.wait_for_function(expected, timeout=FAR * 1000)
                page.click("#voice-listen")  # stop listening before confirming
                page.wait_for_function("!window.__voice.listening", timeout=SOON * 1000)
                page.wait_for_timeout(1500)  # an utterance still being decoded lands first
                if page.evaluate(expected):
                    break
            readback = page.inner_text("#cmd-readback")
            assert readback.startswith("move north 5 meters"), readback
            said = page.evaluate("window.__voice.said")
            assert any(s.startswith("move north 5 meters") for s in said), said
            # Heard and read back, not yet applied: the cluster has not been sent north.
            assert abs(samples(server)[-1].C_des[server.station.cluster.index("yc")] - y0) < 1
            page.click("#cmd-confirm")
            page.wait_for_function("window.__voice.replies.some(r => r.applied)",
                                   timeout=SOON * 1000)
            wait_until(lambda: abs(var(server, "yc") - (y0 + 5.0)) < 0.5, timeout=FAR,
                       what="the cluster to move 5 m north")
            assert errors == []
        finally:
            browser.close()
            pw.stop()


@needs_speech
def test_spoken_stop_latches_the_estop_without_confirmation(tmp_path):
    wav = _wav(tmp_path, "stop")
    with running_server(heartbeat_timeout=3.0) as server:
        pw, browser = _voice_browser(wav)
        try:
            page, errors = _open(browser, server.url)
            assert not server.call(lambda: server.station.estop)
            page.click("#voice-listen")
            wait_until(lambda: server.call(lambda: server.station.estop), timeout=FAR,
                       what="the spoken stop to latch the e-stop")
            page.wait_for_function("window.__pilot.state && window.__pilot.state.estop",
                                   timeout=SOON * 1000)
            evs = server.call(lambda: list(server.station.events))
            assert any(e["kind"] == "heard" and e["words"] == "stop" for e in evs)
            assert not any(e["kind"] == "command_confirmed" for e in evs)
            assert page.is_visible("#estop-banner")
            assert errors == []
        finally:
            browser.close()
            pw.stop()



# ---------------------------------------------------------------------------- clusterspace listen
class _Listener:
    """A running ``clusterspace listen`` whose output lines are collected as they come."""

    def __init__(self, *args: str, env: dict | None = None) -> None:
        import threading

        self.proc = subprocess.Popen(
            [sys.executable, "-m", "clusterspace", "listen", *args], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env={**os.environ, "PYTHONPATH": str(ROOT / "src"), **(env or {})})
        self.lines: list[str] = []
        threading.Thread(target=lambda: self.lines.extend(self.proc.stdout), daemon=True).start()

    def wait_for(self, prefix: str, timeout: float = FAR) -> str:
        def found():
            return next((ln for ln in list(self.lines) if ln.startswith(prefix)), None)
        return wait_until(found, timeout=timeout, interval=0.1,
                          what=f"listen to print {prefix!r}; printed {self.lines}")

    def type(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def close(self) -> int:
        if self.proc.poll() is None:
            try:
                self.type("quit")
            except OSError:
                pass
        try:
            return self.proc.wait(60)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(10)


def _speech(*texts: str) -> np.ndarray:
    from clusterspace.pilot.speech import synthesize

    gap = np.zeros(2 * 16000, np.int16)  # the endpointer closes an utterance on a pause
    return np.concatenate([x for t in texts for x in (synthesize(t, "en-us", 160, pad=0.6),
                                                      gap)])


@needs_speech
def test_listen_reads_a_wav_back_applies_it_on_typed_yes_and_the_cluster_obeys(tmp_path):
    from clusterspace.pilot.speech import write_wav

    wav = tmp_path / "move.wav"
    write_wav(wav, _speech("move north five meters"))
    with running_server(heartbeat_timeout=3.0) as server:
        y0 = var(server, "yc")
        yc = server.station.cluster.index("yc")
        listener = _Listener("--station", server.url, "--wav", str(wav), "--take-control",
                             "--wait", "120")
        try:
            listener.wait_for("in control", timeout=SOON)
            readback = listener.wait_for("read back: ")
            assert readback.startswith("read back: move north 5 meters, to x "), readback
            assert any(ln.startswith("heard: move north five meters") for ln in listener.lines)
            # Read back, not applied: nothing moves before the operator confirms.
            assert abs(samples(server)[-1].C_des[yc] - y0) < 1.0
            assert not any(e["kind"] == "command_confirmed"
                           for e in server.call(lambda: list(server.station.events)))
            listener.type("yes")
            listener.wait_for("done: move north 5 meters", timeout=SOON)
            wait_until(lambda: abs(var(server, "yc") - (y0 + 5.0)) < 0.5, timeout=FAR,
                       what="the cluster to move 5 m north")
            assert not server.call(lambda: server.station.estop)
        finally:
            code = listener.close()
        assert code == 0, listener.lines
        assert "leaving control: the station holds the robots\n" in listener.lines


@needs_speech
def test_listen_on_an_audio_device_confirms_by_voice_and_a_spoken_stop_latches_at_once(
        tmp_path):
    # An ALSA capture device that plays a file: PortAudio opens it like a microphone. It
    # delivers audio as fast as it is read (no clock), so listen drops what its recognizer
    # cannot keep up with: the speech, at the start, is heard; the silence after it is dropped.
    raw = tmp_path / "speech.raw"
    raw.write_bytes(_speech("stretch p to twelve", "yes", "stop").astype("<i2").tobytes())
    (tmp_path / ".asoundrc").write_text(
        'pcm.speech {\n  type file\n  slave.pcm "null"\n  file "/dev/null"\n'
        f'  infile "{raw}"\n  format "raw"\n}}\n')
    with running_server(heartbeat_timeout=3.0) as server:
        p = server.station.cluster.index("p")
        listener = _Listener("--station", server.url, "--device", "speech", "--take-control",
                             env={"HOME": str(tmp_path)})
        try:
            listener.wait_for("listening on speech (16000 Hz)", timeout=SOON)
            listener.wait_for("read back: set p to 12 meters")
            listener.wait_for("heard: yes")
            listener.wait_for("done: set p to 12 meters", timeout=SOON)
            wait_until(lambda: samples(server)[-1].C_des[p] == pytest.approx(12.0),
                       timeout=SOON, what="the confirmed setpoint p = 12")
            wait_until(lambda: server.call(lambda: server.station.estop), timeout=FAR,
                       what="the spoken stop to latch the e-stop")
            listener.wait_for("emergency stop latched", timeout=SOON)
        finally:
            code = listener.close()
        assert code == 0, listener.lines
        evs = server.call(lambda: list(server.station.events))
        assert not any(e["kind"] == "heard" for e in evs)  # heard by listen, not the station
        said = [e for e in evs if e["kind"] == "command"]
        assert [e["text"] for e in said] == ["stretch p to twelve", "yes", "stop"], said
        assert all(e["source"] == "spoken" for e in said)
        confirmed = [e["text"] for e in evs if e["kind"] == "command_confirmed"]
        assert confirmed == ["stretch p to twelve"]  # the stop needed no confirmation


def test_listen_refuses_a_bad_wav_and_an_unreachable_station(tmp_path):
    bad = tmp_path / "not.wav"
    bad.write_text("not audio")
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}

    def listen(*args):
        return subprocess.run([sys.executable, "-m", "clusterspace", "listen", *args],
                              capture_output=True, text=True, env=env, timeout=120,
                              stdin=subprocess.DEVNULL)

    r = listen("--wav", str(bad), "--station", "http://127.0.0.1:9/")
    assert r.returncode == 2 and "--wav" in r.stderr and "expected a PCM WAV file" in r.stderr
    from clusterspace.pilot.speech import write_wav

    good = tmp_path / "ok.wav"
    write_wav(good, np.zeros(1600, np.int16))
    r = listen("--wav", str(good), "--station", "http://127.0.0.1:9/")
    assert r.returncode == 2 and "cannot talk to the station" in r.stderr
    r = listen("--station", "ftp://x")
    assert r.returncode == 2 and "--station: expected http://HOST:PORT/" in r.stderr


def test_a_pronunciation_file_line_without_phones_is_refused_naming_file_and_line(tmp_path):
    from clusterspace.pilot.speech import load_pronunciations

    good = tmp_path / "good.txt"
    good.write_text("# comment\n\n  # indented comment\nstop S T AA P\nstop S T AO P\n")
    assert load_pronunciations(good) == {"stop": ["S T AA P", "S T AO P"]}
    bad = tmp_path / "bad.txt"
    bad.write_text("stop S T AA P\nmeters\n")
    with pytest.raises(ValueError, match=r"bad\.txt:2: expected 'word PHONES'"):
        load_pronunciations(bad)


def test_mixture_weights_are_recovered_from_the_senone_dump_up_to_its_quantization():
    # The adaptation script (scripts/voice_adapt.py) needs the float mixture weights that
    # PocketSphinx's package ships only quantized: one byte of -log_1.0001(w) >> 10 each.
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from voice_adapt import read_sendump, stock_model

    w = read_sendump(stock_model() / "sendump")
    assert w.shape == (5126, 3, 128)  # senones, feature streams, densities of the ptm model
    np.testing.assert_allclose(w.sum(axis=2), 1.0, rtol=1e-9)
    raw = (stock_model() / "sendump").read_bytes()
    q = np.frombuffer(raw[-w.size:], dtype=np.uint8).reshape(3, 128, 5126).transpose(2, 0, 1)
    # Each senone's weights are the dump's up to one scale per feature stream (normalization).
    level = -np.log(w) / np.log(1.0001) / 1024.0 - q
    np.testing.assert_allclose(level, level[:, :, :1].repeat(128, axis=2), atol=1e-6)
    assert np.all((level > -1.0) & (level <= 0.0))


@needs_speech
def test_an_acoustic_model_directory_is_loaded_and_a_bad_one_refused_by_name(tmp_path):
    from clusterspace.pilot.speech import SpeechRecognizer, acoustic_model_options, synthesize

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from voice_adapt import ADAPTED_FILES, stock_model

    whole = tmp_path / "whole"
    shutil.copytree(stock_model(), whole)
    rec = SpeechRecognizer(TRIANGLE, acoustic_model=whole)
    assert Path(rec.decoder.config["hmm"]) == whole
    assert _same(rec.transcribe(synthesize("stretch p to twelve", "en-us", 160)),
                 "stretch p to twelve")
    # The adapted parameters alone: the rest comes from the stock model.
    part = tmp_path / "part"
    part.mkdir()
    for f in ADAPTED_FILES:
        shutil.copy(stock_model() / f, part / f)
    opts = acoustic_model_options(part)
    assert Path(opts["hmm"]) == stock_model() and Path(opts["mean"]) == part / "means"
    assert Path(opts["sendump"]) == part / "sendump"
    rec = SpeechRecognizer(TRIANGLE, acoustic_model=part)
    assert Path(rec.decoder.config["mean"]) == part / "means"
    (whole / "means").unlink()
    with pytest.raises(ValueError, match=r"acoustic_model .*missing means"):
        SpeechRecognizer(TRIANGLE, acoustic_model=whole)
    (part / "sendump").unlink()
    with pytest.raises(ValueError, match=r"acoustic_model .*missing sendump"):
        SpeechRecognizer(TRIANGLE, acoustic_model=part)
    with pytest.raises(ValueError, match=r"lead: expected seconds >= 0"):
        SpeechRecognizer(TRIANGLE, lead=-0.1)
    # clusterspace listen --acoustic-model stock | adapted | DIR
    from clusterspace.commands.listen import recognizer_settings
    from clusterspace.pilot.speech import ADAPTED_MODEL, ADAPTED_SETTINGS

    assert recognizer_settings("stock") == {}
    assert recognizer_settings("adapted") == ADAPTED_SETTINGS
    assert ADAPTED_SETTINGS["acoustic_model"] == ADAPTED_MODEL
    assert recognizer_settings(str(whole)) == {**ADAPTED_SETTINGS, "acoustic_model": str(whole)}


@needs_speech
def test_the_adapted_model_hears_commands_and_stops_of_a_voice_it_was_not_adapted_on():
    # en-us+f4 is the development voice held out of the adaptation (scripts/voice_adapt.py).
    from clusterspace.pilot.speech import ADAPTED_SETTINGS, SpeechRecognizer, synthesize

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from voice_adapt import TRAIN_VOICES

    assert not any(v.endswith("+f4") or v in ("en-us", "en+f3") for v in TRAIN_VOICES)
    rec = SpeechRecognizer(TRIANGLE, **ADAPTED_SETTINGS)
    rng = np.random.default_rng(11)
    wrong = []
    # Clean speech: stop recall in noise falls short of the target (docs/voice.md's table).
    for text in ("stop", "emergency stop", "set p to twelve", "turn left ninety degrees",
                 "hold position"):
        for speed in (145, 185):
            heard = rec.transcribe(synthesize(text, "en-us+f4", speed))
            if not _same(heard, text):
                wrong.append((text, speed, heard))
    assert wrong == []
    # Speech from the stream's first sample: no audio before it to lead with.
    assert _same(rec.transcribe(synthesize("stop", "en-us+f4", 160, pad=0.0)), "stop")
    noise = np.clip(rng.normal(0, 600, 3 * 16000), -32768, 32767).astype(np.int16)
    assert not any(parse_command(h, TRIANGLE).kind == "stop" for h in rec.transcribe(noise))


def test_the_training_mixes_hold_out_the_test_sentences_and_weight_stops_and_low_snr():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from voice_adapt import CONFUSABLE_NUMBERS, training_set

    from voice_accuracy import COMMANDS, DEV_COMMANDS, STOPS

    wide, low = training_set(600, 7, "wide"), training_set(600, 7, "lowsnr")
    assert training_set(600, 7, "lowsnr") == low  # deterministic

    def counts(clips):
        stops = sum(text in STOPS for text, *_ in clips)
        under_8 = sum(snr is not None and snr < 8.0 for *_, snr in clips)
        numbers = sum(bool(CONFUSABLE_NUMBERS & set(text.split())) for text, *_ in clips)
        return stops, under_8, numbers

    for clips in (wide, low):
        # Drawn sentences are never a test command; the fixed ones are the development set's
        # (three of which, "pause", "resume", "form a triangle", the test set shares).
        test_only = set(COMMANDS) - set(STOPS) - set(DEV_COMMANDS)
        assert not any(text in test_only for text, *_ in clips)
        assert all(snr is None or 0.0 <= snr <= 25.0 for *_, snr in clips)
    (ws, w8, wn), (ls, l8, ln) = counts(wide), counts(low)
    assert ls > 2 * ws and l8 > 1.5 * w8 and ln > 1.2 * wn
    with pytest.raises(ValueError, match=r"mix 'loud': expected one of wide, lowsnr"):
        training_set(10, 7, "loud")
