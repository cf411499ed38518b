"""Offline speech recognition of pilot commands: PocketSphinx constrained by the command grammar.

The recognizer hears only what the command language (:mod:`clusterspace.pilot.language`) can
say for this cluster: the JSGF grammar is rendered from the same grammar tree that parses typed
commands, with the cluster's own variable names. Audio is mono 16-bit PCM at 16 kHz (the page
resamples the microphone with Web Audio; :func:`resample` converts files). An endpointer
(PocketSphinx's voice-activity detector) cuts the stream into utterances; each one is decoded
as it ends and its words handed on. Nothing leaves the machine: PocketSphinx's Python package
ships its English acoustic model and dictionary.

Needs the ``voice`` extra (``pip install clusterspace[voice]``).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.pilot.language import CommandError, jsgf_grammar, parse_command

__all__ = ["ADAPTED_MODEL", "ADAPTED_SETTINGS", "DECODER_OPTIONS", "ESPEAK_VARIANT_OPTIONS",
           "PRONUNCIATIONS", "SAMPLE_RATE", "SpeechRecognizer", "StreamingRecognizer",
           "acoustic_model_options", "add_noise", "load_pronunciations", "resample",
           "spectral_subtraction", "synthesize", "write_wav"]

#: The recognizer's sample rate, Hz (PocketSphinx's English model is trained at 16 kHz).
SAMPLE_RATE = 16000
#: Alternate pronunciations of the grammar's words (as espeak-ng says them, in CMU phones),
#: written by ``scripts/voice_pronunciations.py``.
PRONUNCIATIONS = Path(__file__).with_name("pronunciations.txt")
#: PocketSphinx's English model MAP-adapted to espeak-ng speech (many voices, speeds and noise
#: levels, none of the benchmark's test voices) by ``scripts/voice_adapt.py``: its adapted
#: parameters only, the rest is the bundled model's (:func:`acoustic_model_options`).
ADAPTED_MODEL = Path(__file__).with_name("acoustic_espeak")
#: The recognizer settings measured with :data:`ADAPTED_MODEL` (docs/voice.md):
#: ``SpeechRecognizer(cluster, **ADAPTED_SETTINGS)``.
ADAPTED_SETTINGS: dict[str, Any] = {"acoustic_model": ADAPTED_MODEL, "lead": 0.3,
                                    "endpointer": {"ratio": 0.5}}
#: PocketSphinx's settings (its defaults, no language model: the grammar is the search).
DECODER_OPTIONS: dict[str, Any] = {"loglevel": "FATAL", "lm": None, "samprate": SAMPLE_RATE}
#: The trial variant measured in docs/voice.md and not adopted (it lost a clean "stop" on both
#: the development and the test set): seeded dither, with :data:`PRONUNCIATIONS` added.
ESPEAK_VARIANT_OPTIONS: dict[str, Any] = {"dither": True, "seed": 1}
#: An utterance longer than this is cut and decoded (no command takes this long to say), s.
MAX_UTTERANCE = 8.0


def spectral_subtraction(pcm: ArrayLike, over: float = 2.0, floor: float = 0.05
                         ) -> NDArray[np.int16]:
    """``pcm`` (16 kHz) with its stationary noise taken out by power spectral subtraction.

    The noise power spectrum is the mean over the quietest fifth of the 32 ms frames (the
    pauses around the words); each frame's power is reduced by ``over`` times it, keeping at
    least ``floor`` of the power (a floor keeps "musical noise" down). Clean audio, whose
    quiet frames are silent, passes unchanged.

    Parameters
    ----------
    pcm : array_like
        16-bit samples at :data:`SAMPLE_RATE`.
    over : float
        Over-subtraction factor.
    floor : float
        Smallest gain on any frequency bin's power.
    """
    from scipy.signal import istft, stft

    x = np.asarray(pcm, dtype=float)
    if len(x) < 2048:
        return np.asarray(pcm, dtype=np.int16)
    _, _, z = stft(x, fs=SAMPLE_RATE, nperseg=512, noverlap=384)
    power = np.abs(z) ** 2
    energy = power.sum(axis=0)
    noise = power[:, energy <= np.percentile(energy, 20)].mean(axis=1, keepdims=True)
    gain = np.maximum(1.0 - over * noise / np.maximum(power, 1e-12), floor)
    _, y = istft(np.sqrt(gain) * z, fs=SAMPLE_RATE, nperseg=512, noverlap=384)
    out = np.zeros_like(x)
    out[:min(len(x), len(y))] = y[:len(x)]
    return np.clip(np.round(out), -32768, 32767).astype(np.int16)


def load_pronunciations(path: Any = PRONUNCIATIONS) -> dict[str, list[str]]:
    """Alternate pronunciations from a ``word PHONES`` file.

    Parameters
    ----------
    path : str or Path
        A text file of lines ``word PH1 PH2 ...`` (CMU phones); blank lines and lines whose
        first character other than a space is ``#`` are skipped. Default: the bundled
        :data:`PRONUNCIATIONS`, espeak-ng's pronunciations of the grammar's words.

    Returns
    -------
    dict of str to list of str
        Each word's pronunciations, in file order.

    Raises
    ------
    ValueError
        A line with a word and no phones, naming the file and the line.
    """
    out: dict[str, list[str]] = {}
    for n, line in enumerate(Path(path).read_text().splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split(None, 1)
        if len(parts) < 2:
            raise ValueError(f"{path}:{n}: expected 'word PHONES', got {line!r}")
        out.setdefault(parts[0], []).append(parts[1].strip())
    return out


def resample(pcm: ArrayLike, rate: int) -> NDArray[np.int16]:
    """Mono PCM at ``rate`` Hz as 16-bit samples at :data:`SAMPLE_RATE`."""
    from math import gcd

    from scipy.signal import resample_poly

    x = np.asarray(pcm, dtype=float)
    if rate != SAMPLE_RATE:
        g = gcd(SAMPLE_RATE, int(rate))
        x = resample_poly(x, SAMPLE_RATE // g, int(rate) // g)
    return np.clip(np.round(x), -32768, 32767).astype(np.int16)


def acoustic_model_options(path: str | Path) -> dict[str, str]:
    """PocketSphinx settings that load the acoustic model in directory ``path``.

    A whole model directory (with its ``mdef``) is PocketSphinx's ``hmm``. A directory of
    adapted parameters only (``means``, ``variances``, ``transition_matrices`` and ``sendump``
    or ``mixture_weights``, as :data:`ADAPTED_MODEL`) takes the rest (model definition, front
    end, fillers) from the bundled English model it was adapted from.

    Raises
    ------
    ValueError
        ``path`` lacks one of the parameter files (named).
    """
    from pocketsphinx import get_model_path

    hmm = Path(path).expanduser()
    missing = [f for f in ("means", "variances", "transition_matrices") if not (hmm / f).is_file()]
    if not (hmm / "sendump").is_file() and not (hmm / "mixture_weights").is_file():
        missing.append("sendump")
    if missing:
        raise ValueError(f"acoustic_model {str(hmm)!r}: expected an acoustic model directory, "
                         f"missing {', '.join(missing)}")
    if (hmm / "mdef").is_file():
        return {"hmm": str(hmm)}
    out = {"hmm": str(Path(get_model_path()) / "en-us" / "en-us"), "mean": str(hmm / "means"),
           "var": str(hmm / "variances"), "tmat": str(hmm / "transition_matrices")}
    if (hmm / "sendump").is_file():
        out["sendump"] = str(hmm / "sendump")
    else:
        out["mixw"] = str(hmm / "mixture_weights")
    return out


class SpeechRecognizer:
    """PocketSphinx with the command grammar of one cluster.

    Parameters
    ----------
    cluster : Cluster
        Whose variables the grammar names.
    denoise : bool
        Take stationary noise out of each utterance (:func:`spectral_subtraction`, with the
        noise measured on it and the second of audio before it) and decode it whole when it
        ends; False (the default) decodes the raw audio as it streams in.
    options : dict, optional
        PocketSphinx decoder settings laid over :data:`DECODER_OPTIONS` (for example
        :data:`ESPEAK_VARIANT_OPTIONS`).
    pronunciations : mapping of str to list of str, optional
        Alternate pronunciations (CMU phones) added for words the dictionary has; others are
        skipped (:func:`load_pronunciations` reads them from a file).
    endpointer : dict, optional
        Keyword arguments of ``pocketsphinx.Endpointer`` (the utterance detector).
    acoustic_model : str or Path, optional
        An acoustic model directory (:func:`acoustic_model_options`), e.g.
        :data:`ADAPTED_MODEL`; default PocketSphinx's bundled English model.
    lead : float
        Seconds of audio from before the endpointer's start of speech decoded with each
        utterance. The endpointer opens only once most of its 0.3 s window is voiced, so a
        word's unvoiced start (the "s" of "stop", masked further by noise) falls before it;
        0 decodes only what the endpointer marks.

    Attributes
    ----------
    grammar : str
        The JSGF text in use (words the dictionary lacks are left out of it).
    """

    def __init__(self, cluster: Any, denoise: bool = False,
                 options: dict[str, Any] | None = None,
                 pronunciations: Mapping[str, list[str]] | None = None,
                 endpointer: dict[str, Any] | None = None,
                 acoustic_model: str | Path | None = None, lead: float = 0.0) -> None:
        from pocketsphinx import Decoder, Endpointer

        extra = {} if acoustic_model is None else acoustic_model_options(acoustic_model)

        self.cluster = cluster
        self.denoise = denoise
        self._speech: list[bytes] = []
        self._recent = b""  # the last second of audio fed, for the noise before an utterance
        self._context = b""
        self.decoder = Decoder(**{**DECODER_OPTIONS, **extra, **(options or {})})
        for word, prons in (pronunciations or {}).items():
            if self.decoder.lookup_word(word) is None:
                continue
            for i, phones in enumerate(prons):
                self.decoder.add_word(f"{word}({10 + i})", phones, False)
        self.grammar = jsgf_grammar(
            cluster, known=lambda w: self.decoder.lookup_word(w) is not None)
        self.decoder.add_jsgf_string("command", self.grammar)
        self.decoder.activate_search("command")
        self.endpointer = Endpointer(sample_rate=SAMPLE_RATE, **(endpointer or {}))
        self._buf = b""
        self._frames = 0
        self._in_utt = False
        if lead < 0:
            raise ValueError(f"lead: expected seconds >= 0, got {lead!r}")
        self.lead = float(lead)
        self._history = b""  # the last frames fed to the endpointer, for the lead
        self._fed = 0  # frames fed to the endpointer

    def _words(self, hyp: Any) -> str | None:
        """A hypothesis's words if they are a whole command, else None.

        When no path reaches the grammar's end (a clip cut short, noise), PocketSphinx returns
        the best partial path ("follow"); that is not a command and is dropped.
        """
        if hyp is None or not hyp.hypstr:
            return None
        try:
            parse_command(hyp.hypstr.split(), self.cluster)
        except CommandError:
            return None
        return hyp.hypstr

    def decode(self, pcm: ArrayLike) -> str | None:
        """The words of one whole utterance (16 kHz samples), or None if nothing matched."""
        data = np.asarray(pcm, dtype=np.int16).tobytes()
        self.decoder.start_utt()
        self.decoder.process_raw(data, full_utt=True)
        self.decoder.end_utt()
        return self._words(self.decoder.hyp())

    def feed(self, data: bytes) -> list[str]:
        """Stream audio (16-bit little-endian PCM bytes); return utterances that ended in it.

        The endpointer opens an utterance when speech starts and closes it after a short
        silence (or :data:`MAX_UTTERANCE`); each closed utterance is decoded and its words, if
        any, returned.
        """
        out: list[str] = []
        ep = self.endpointer
        self._buf += data
        if self.denoise:
            self._recent = (self._recent + data)[-2 * SAMPLE_RATE:]
        n = ep.frame_bytes
        max_frames = int(MAX_UTTERANCE / ep.frame_length)
        keep = 2 * round((self.lead + 1.0) * SAMPLE_RATE)
        while len(self._buf) >= n:
            frame, self._buf = self._buf[:n], self._buf[n:]
            was = ep.in_speech
            speech = ep.process(frame)
            self._fed += 1
            if self.lead:
                self._history = (self._history + frame)[-keep:]
            if speech is None:
                continue
            if not was or not self._in_utt:
                self._start()
                lead = self._before(ep.speech_start) if self.lead else b""
                if lead:  # (none at the very start of a stream)
                    self._process(lead)
            self._process(speech)
            self._frames += 1
            if not ep.in_speech or self._frames >= max_frames:
                words = self._end()
                if words is not None:
                    out.append(words)
        return out

    def _before(self, start: float) -> bytes:
        """The :attr:`lead` seconds of audio fed before time ``start`` (s into the stream)."""
        end_t = self._fed * self.endpointer.frame_length  # where the history ends
        begin_t = end_t - len(self._history) / (2 * SAMPLE_RATE)
        b = 2 * round((start - begin_t) * SAMPLE_RATE)
        a = max(0, b - 2 * round(self.lead * SAMPLE_RATE))
        return self._history[a:max(a, b)]

    def _start(self) -> None:
        self._in_utt, self._frames, self._speech = True, 0, []
        self._context = self._recent
        if not self.denoise:
            self.decoder.start_utt()

    def _process(self, speech: bytes) -> None:
        if self.denoise:
            self._speech.append(speech)
        else:
            self.decoder.process_raw(speech)

    def _end(self) -> str | None:
        """Close the open utterance; its words if they are a whole command."""
        self._in_utt = False
        if self.denoise:
            # Denoised with the audio heard before it: its pauses give the noise spectrum.
            k = len(self._context) // 2
            pcm = spectral_subtraction(np.frombuffer(self._context + b"".join(self._speech),
                                                     dtype="<i2"))[k:]
            self._speech, self._context = [], b""
            return self.decode(pcm)
        self.decoder.end_utt()
        return self._words(self.decoder.hyp())

    def flush(self) -> list[str]:
        """End the stream: decode an utterance still open."""
        out: list[str] = []
        speech = self.endpointer.end_stream(self._buf) if self._buf else None
        self._buf = b""
        if self._in_utt:
            if speech:
                self._process(speech)
            words = self._end()
            if words is not None:
                out.append(words)
        return out

    def transcribe(self, pcm: ArrayLike, chunk: int = 4096) -> list[str]:
        """Stream a whole recording through :meth:`feed` as the station would; every utterance.

        Parameters
        ----------
        pcm : array_like
            16 kHz 16-bit samples.
        chunk : int
            Samples per chunk (the page sends 4096-sample chunks).
        """
        data = np.asarray(pcm, dtype=np.int16)
        out: list[str] = []
        for i in range(0, len(data), chunk):
            out += self.feed(data[i:i + chunk].tobytes())
        return out + self.flush()


class StreamingRecognizer:
    """A :class:`SpeechRecognizer` on its own thread, fed audio chunks without waiting.

    Parameters
    ----------
    cluster : Cluster
        Whose command grammar to hear.
    heard : callable
        ``heard(words)`` for each recognized utterance, called on the worker thread (the
        server hands it to its event loop).
    max_backlog : int
        Chunks queued beyond this are dropped (the recognizer fell behind); counted in
        :attr:`dropped`.
    settings : dict, optional
        Keyword arguments of :class:`SpeechRecognizer` (e.g. :data:`ADAPTED_SETTINGS`);
        default its own defaults (the stock model).
    """

    def __init__(self, cluster: Any, heard: Callable[[str], None], max_backlog: int = 64,
                 settings: Mapping[str, Any] | None = None) -> None:
        self.cluster = cluster
        self.settings = dict(settings or {})
        self.recognizer: SpeechRecognizer | None = None  # built on the worker thread
        self.heard = heard
        self.dropped = 0
        self._q: queue.Queue[bytes | None] = queue.Queue(maxsize=max_backlog)
        self._thread = threading.Thread(target=self._run, name="clusterspace-speech",
                                        daemon=True)
        self._thread.start()

    def feed(self, data: bytes) -> None:
        """Queue a chunk of 16 kHz 16-bit PCM (never waits)."""
        try:
            self._q.put_nowait(bytes(data))
        except queue.Full:
            self.dropped += 1

    def close(self) -> None:
        """Stop the worker thread (pending audio is decoded first)."""
        try:
            self._q.put(None, timeout=1.0)
        except queue.Full:
            pass
        self._thread.join(5.0)

    def _run(self) -> None:
        import logging

        # Loading the acoustic model takes a second or more: never on the caller's thread
        # (the station's event loop); audio that arrives meanwhile waits in the queue.
        try:
            self.recognizer = rec = SpeechRecognizer(self.cluster, **self.settings)
        except Exception:
            logging.getLogger("clusterspace.pilot").exception("speech recognizer failed to load")
            return
        while True:
            data = self._q.get()
            try:
                words = rec.flush() if data is None else rec.feed(data)
                for w in words:
                    self.heard(w)
            except Exception:  # a decoder failure drops the audio, never the station
                logging.getLogger("clusterspace.pilot").exception("speech recognition failed")
            if data is None:
                return


def synthesize(text: str, voice: str = "en-us", speed: int = 160, pad: float = 0.5
               ) -> NDArray[np.int16]:
    """Speech for ``text`` from espeak-ng (offline), as 16 kHz 16-bit samples.

    Parameters
    ----------
    text : str
        What to say.
    voice : str
        An espeak-ng voice (``en-us``, ``en``, ``en-us+m3``, ``en+f3``, ...).
    speed : int
        Words per minute.
    pad : float
        Seconds of silence before and after.

    Raises
    ------
    FileNotFoundError
        espeak-ng is not installed (Debian package ``espeak-ng``).
    """
    import io
    import subprocess
    import wave

    out = subprocess.run(["espeak-ng", "-v", voice, "-s", str(int(speed)), "--stdout", text],
                         capture_output=True, check=True, timeout=60).stdout
    with wave.open(io.BytesIO(out)) as w:
        rate = w.getframerate()
        x = np.frombuffer(w.readframes(w.getnframes()), dtype="<i2")
    silence = np.zeros(int(pad * SAMPLE_RATE), dtype=np.int16)
    return np.concatenate([silence, resample(x, rate), silence])


def add_noise(pcm: ArrayLike, snr_db: float | None, rng: np.random.Generator
              ) -> NDArray[np.int16]:
    """``pcm`` with white Gaussian noise at ``snr_db`` below its speech power (None: clean).

    The speech power is the mean square of the samples louder than 1 % of full scale, so
    the silent padding does not dilute it.
    """
    x = np.asarray(pcm, dtype=float)
    if snr_db is None:
        return np.asarray(pcm, dtype=np.int16)
    loud = x[np.abs(x) > 327.0]
    power = float(np.mean(loud**2)) if loud.size else 1.0
    noise = rng.normal(0.0, np.sqrt(power / 10 ** (snr_db / 10.0)), size=x.shape)
    return np.clip(np.round(x + noise), -32768, 32767).astype(np.int16)


def write_wav(path: Any, pcm: ArrayLike, rate: int = SAMPLE_RATE) -> None:
    """Write mono 16-bit PCM as a WAV file (what Chromium's fake microphone plays)."""
    import wave

    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(np.asarray(pcm, dtype="<i2").tobytes())
