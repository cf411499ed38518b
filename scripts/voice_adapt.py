"""Build an acoustic model adapted to espeak-ng speech: MAP adaptation on many voices, in noise.

PocketSphinx's English model hears espeak-ng's synthetic voices poorly (docs/voice.md). This
script adapts it by maximum a posteriori (MAP) re-estimation of its means, variances, mixture
weights and transition matrices, with Debian's SphinxTrain, on a multi-condition training set
synthesized here from nothing:

- voices: :data:`TRAIN_VOICES`, espeak-ng voices and variants that are neither the test set's
  (``en-us``, ``en+f3``) nor the development voice held out to show generalization across voices
  (``en-us+f4``: no ``+f4`` variant at all);
- speeds :data:`TRAIN_SPEEDS` words per minute (not the test's 150/190 nor the development
  set's 140/175);
- sentences (the ``lowsnr`` mix, default): a quarter the development set's commands and the stop
  phrases, a quarter the stop phrases, a quarter sentences drawn at random from the command
  grammar (:func:`random_sentence`) that hold a number the model confused (fifteen / fifty,
  seven / seventy, ...: :data:`CONFUSABLE_NUMBERS`), a quarter any drawn sentence; a drawn
  sentence is never one of the test set's 24 commands;
- white noise at a random SNR (clean for a quarter of the clips, 0 to 8 dB for three eighths,
  else 8 to 25 dB), from seeds other than the benchmark's. ``--mix wide`` is the previous
  round's set (a third fixed sentences, a third clean, else 0 to 25 dB).

Steps: the stock model is copied, its mixture weights recovered from PocketSphinx's quantized
``sendump`` (its Python package ships no ``mixture_weights``, which ``bw`` needs), features
computed with ``sphinx_fe`` (the model's front-end settings), Baum-Welch counts collected with
``bw``, ``map_adapt`` writes the adapted parameters and ``mk_s2sendump`` the adapted mixture
weights in PocketSphinx's form. The adapted parameters (``means``, ``variances``,
``transition_matrices``, ``sendump``) are written to ``--out``, by default the bundled
``src/clusterspace/pilot/acoustic_espeak`` (:data:`clusterspace.pilot.speech.ADAPTED_MODEL`);
``SpeechRecognizer(cluster, acoustic_model=PATH)`` loads them with the rest of the stock model
(``benchmarks/voice_accuracy.py --model adapted [--model-dir PATH]``). Deterministic: the same
arguments give the same clips, noise and model.

For an operator's own voice: record a few hundred commands (16 kHz mono WAV) with their
transcripts and run the same steps on them (``--recordings DIR``: ``*.wav`` each beside a
``*.txt`` of its words).

Needs Debian's ``sphinxtrain``, ``sphinxbase-utils`` and ``pocketsphinx`` packages
(``apt-get install sphinxtrain sphinxbase-utils pocketsphinx espeak-ng``) and the ``voice``
extra.

    PYTHONPATH=src python scripts/voice_adapt.py [--out DIR] [--clips 2400] [--seed 7]
"""

from __future__ import annotations

import argparse
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from clusterspace.pilot.speech import ADAPTED_MODEL

SPHINXTRAIN = Path("/usr/lib/sphinxtrain")
#: Training voices: none is a test voice (``en-us``, ``en+f3``) or the held-out ``+f4``.
TRAIN_VOICES = [
    "en-gb", "en-gb-x-rp", "en-gb-scotland", "en-gb-x-gbclan", "en-gb-x-gbcwmd", "en-029",
    "en-us-nyc", "en-us+m1", "en-us+m2", "en-us+m3", "en-us+m4", "en-us+m5", "en-us+m6",
    "en-us+m7", "en+f1", "en+f2", "en+f5", "en-us+f1", "en-us+f2", "en-us+f5", "en-gb+klatt",
    "en-us+klatt2", "en-029+m2", "en-gb-scotland+f2",
]
#: The files written (the parameters MAP changes).
ADAPTED_FILES = ("means", "variances", "transition_matrices", "sendump")
TRAIN_SPEEDS = [130, 145, 165, 180, 205]
#: The model's front end (its ``feat.params``), for ``sphinx_fe``.
FRONT_END = ["-samprate", "16000", "-lowerf", "130", "-upperf", "6800", "-nfilt", "25",
             "-transform", "dct", "-lifter", "22", "-remove_noise", "yes", "-dither", "no"]
FEATURES = ["-feat", "1s_c_d_dd", "-svspec", "0-12/13-25/26-38", "-cmn", "batch",
            "-agc", "none", "-varnorm", "no", "-ts2cbfn", ".ptm."]


def stock_model() -> Path:
    """PocketSphinx's bundled English acoustic model directory."""
    from pocketsphinx import get_model_path

    return Path(get_model_path()) / "en-us" / "en-us"


def stock_dictionary() -> Path:
    from pocketsphinx import get_model_path

    return Path(get_model_path()) / "en-us" / "cmudict-en-us.dict"


def read_sendump(path: Path) -> np.ndarray:
    """Mixture weights (senone, feature, density) from PocketSphinx's quantized ``sendump``.

    The dump stores each weight as ``-log_1.0001(w) >> 10`` in one byte, laid out by feature,
    then density, then senone; the weights are recovered up to that quantization and each
    senone's weights normalized per feature.
    """
    b = Path(path).read_bytes()
    off, n_feat = 0, None
    while True:
        (n,) = struct.unpack_from("<i", b, off)
        off += 4
        if n == 0:
            break
        line = b[off:off + n].rstrip(b"\0").decode("latin-1")
        off += n
        if line.startswith("feature_count "):
            n_feat = int(line.split()[1])
    n_density, n_sen = struct.unpack_from("<ii", b, off)
    off += 8
    if n_feat is None or len(b) - off != n_feat * n_density * n_sen:
        raise ValueError(f"{path}: not an unclustered PocketSphinx senone dump")
    q = np.frombuffer(b, dtype=np.uint8, count=n_feat * n_density * n_sen, offset=off)
    q = q.reshape(n_feat, n_density, n_sen).astype(float)
    w = np.exp(-q * 1024.0 * np.log(1.0001)).transpose(2, 0, 1)  # senone, feature, density
    return w / w.sum(axis=2, keepdims=True)


def write_mixw(path: Path, w: np.ndarray) -> None:
    """Write mixture weights in SphinxTrain's (Sphinx-3) binary format."""
    n_sen, n_feat, n_density = w.shape
    head = b"s3\nversion 1.0\n"
    pad = (4 - (len(head) + len(b"endhdr\n")) % 4) % 4
    with open(path, "wb") as f:
        f.write(head + b" " * pad + b"endhdr\n")
        f.write(struct.pack("<iiiii", 0x11223344, n_sen, n_feat, n_density,
                            n_sen * n_feat * n_density))
        f.write(np.ascontiguousarray(w, dtype="<f4").tobytes())


def random_sentence(rules: dict, rng: np.random.Generator) -> str:
    """A sentence drawn from the command grammar (each option and optional word at random)."""
    from clusterspace.pilot.language import Alt, Num, Opt, Rule, Seq, Tag, Words

    def go(e) -> list[str]:
        if isinstance(e, Words):
            return e.text.split()
        if isinstance(e, Seq):
            return [w for x in e.items for w in go(x)]
        if isinstance(e, Alt):
            return go(e.options[rng.integers(len(e.options))])
        if isinstance(e, Opt):
            return go(e.item) if rng.random() < 0.5 else []
        if isinstance(e, Tag):
            return go(e.item)
        if isinstance(e, Rule):
            return go(rules[e.name])
        if isinstance(e, Num):
            return go(rules["number"])
        raise TypeError(f"unknown grammar expression {e!r}")

    return " ".join(go(rules["command"]))


#: Number words the adapted model confused (docs/voice.md): sentences with them are drawn
#: more often by the ``lowsnr`` mix.
CONFUSABLE_NUMBERS = {"thirteen", "thirty", "fourteen", "forty", "fifteen", "fifty", "sixteen",
                      "sixty", "seventeen", "seventy", "eighteen", "eighty", "nineteen",
                      "ninety", "seven", "twelve", "twenty"}
#: Training mixes: ``wide`` (a third fixed sentences, a third clean, else 0 to 25 dB) and
#: ``lowsnr`` (more stops, more confusable numbers, half the noisy clips at 0 to 8 dB).
MIXES = ("wide", "lowsnr")


def training_set(n: int, seed: int, mix: str = "wide"
                 ) -> list[tuple[str, str, int, float | None]]:
    """``n`` clips (sentence, voice, speed, SNR in dB or None for clean), drawn from ``seed``.

    ``mix`` is one of :data:`MIXES`.
    """
    import clusterspace as cs
    from clusterspace.pilot.language import command_grammar

    if mix not in MIXES:
        raise ValueError(f"mix {mix!r}: expected one of {', '.join(MIXES)}")
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from voice_accuracy import COMMANDS, DEV_COMMANDS, STOPS

    rules = command_grammar(cs.cluster("triangle3"))
    rng = np.random.default_rng([seed, 71])
    test = set(COMMANDS)
    fixed = [*DEV_COMMANDS, *STOPS, *STOPS]  # stops twice: they matter most

    def drawn(numbers: bool) -> str:
        text = random_sentence(rules, rng)
        while text in test or (numbers and not CONFUSABLE_NUMBERS & set(text.split())):
            text = random_sentence(rules, rng)
        return text

    out = []
    for i in range(n):
        if mix == "wide":
            text = fixed[(i // 3) % len(fixed)] if i % 3 == 0 else drawn(False)
        else:  # a quarter each: fixed sentences, stops, confusable numbers, any sentence
            k = i % 4
            text = (fixed[(i // 4) % len(fixed)] if k == 0 else STOPS[(i // 4) % len(STOPS)]
                    if k == 1 else drawn(k == 2))
        voice = TRAIN_VOICES[rng.integers(len(TRAIN_VOICES))]
        speed = int(TRAIN_SPEEDS[rng.integers(len(TRAIN_SPEEDS))])
        if mix == "wide":
            snr = None if rng.random() < 1 / 3 else float(rng.uniform(0.0, 25.0))
        else:
            u = rng.random()
            snr = (None if u < 0.25 else float(rng.uniform(0.0, 8.0)) if u < 0.625
                   else float(rng.uniform(8.0, 25.0)))
        out.append((text, voice, speed, snr))
    return out


def run(cmd: list[str], log: Path) -> None:
    with open(log, "a") as f:
        f.write("$ " + " ".join(map(str, cmd)) + "\n")
        f.flush()
        r = subprocess.run([str(c) for c in cmd], stdout=f, stderr=subprocess.STDOUT)
    if r.returncode:
        raise SystemExit(f"{cmd[0]} failed (exit {r.returncode}); see {log}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ADAPTED_MODEL,
                    help="the adapted model directory")
    ap.add_argument("--clips", type=int, default=2400, help="synthesized training clips")
    ap.add_argument("--seed", type=int, default=7, help="clips, voices and noise (not the "
                    "benchmark's seeds 1 and 1001)")
    ap.add_argument("--recordings", type=Path, default=None,
                    help="adapt on these recordings instead (DIR of NAME.wav + NAME.txt)")
    ap.add_argument("--mllr", action="store_true", help="MLLR transform of the means first")
    ap.add_argument("--mix", choices=MIXES, default="lowsnr", help="the training set's mix of "
                    "sentences and noise levels (training_set)")
    args = ap.parse_args()

    from clusterspace.pilot.speech import SAMPLE_RATE, add_noise, synthesize, write_wav

    for tool in ("sphinx_fe", "pocketsphinx_mdef_convert"):
        if shutil.which(tool) is None:
            raise SystemExit(f"{tool} not found: apt-get install sphinxbase-utils pocketsphinx")
    if not (SPHINXTRAIN / "bw").exists():
        raise SystemExit(f"{SPHINXTRAIN / 'bw'} not found: apt-get install sphinxtrain")
    t0 = time.perf_counter()
    out: Path = args.out.expanduser()
    work = Path(tempfile.gettempdir()) / f"clusterspace-voice-adapt-{out.name}"
    shutil.rmtree(work, ignore_errors=True)
    (work / "wav").mkdir(parents=True)
    log = work / "log.txt"
    base = work / "base"
    shutil.copytree(stock_model(), base)
    run(["pocketsphinx_mdef_convert", "-text", base / "mdef", base / "mdef.txt"], log)
    write_mixw(base / "mixture_weights", read_sendump(base / "sendump"))

    # The training clips and their transcripts.
    ids, lines = [], []
    if args.recordings is not None:
        for wav in sorted(Path(args.recordings).glob("*.wav")):
            txt = wav.with_suffix(".txt")
            if not txt.exists():
                raise SystemExit(f"{wav}: no transcript {txt.name} beside it")
            shutil.copy(wav, work / "wav" / wav.name)
            ids.append(wav.stem)
            lines.append(f"<s> {txt.read_text().strip().lower()} </s> ({wav.stem})")
        if not ids:
            raise SystemExit(f"{args.recordings}: no .wav files")
    else:
        clips = training_set(args.clips, args.seed, args.mix)
        rng = np.random.default_rng([args.seed, 97])
        for i, (text, voice, speed, snr) in enumerate(clips):
            name = f"c{i:05d}"
            write_wav(work / "wav" / f"{name}.wav", add_noise(synthesize(text, voice, speed),
                                                               snr, rng), SAMPLE_RATE)
            ids.append(name)
            lines.append(f"<s> {text} </s> ({name})")
    (work / "train.fileids").write_text("\n".join(ids) + "\n")
    (work / "train.transcription").write_text("\n".join(lines) + "\n")
    print(f"{len(ids)} clips written in {time.perf_counter() - t0:.0f} s", flush=True)

    run(["sphinx_fe", *FRONT_END, "-c", work / "train.fileids", "-di", work / "wav",
         "-do", work / "wav", "-ei", "wav", "-eo", "mfc", "-mswav", "yes"], log)
    (work / "accum").mkdir()
    model = ["-moddeffn", base / "mdef.txt", "-meanfn", base / "means",
             "-varfn", base / "variances", "-mixwfn", base / "mixture_weights",
             "-tmatfn", base / "transition_matrices"]
    bw = [SPHINXTRAIN / "bw", "-hmmdir", base, *model, *FEATURES,
          "-dictfn", stock_dictionary(), "-fdictfn", base / "noisedict",
          "-ctlfn", work / "train.fileids", "-lsnfn", work / "train.transcription",
          "-cepdir", work / "wav", "-cepext", "mfc"]
    if args.mllr:
        run([*bw, "-accumdir", work / "accum"], log)
        (work / "accum").rename(work / "accum_mllr")
        (work / "accum").mkdir()
        run([SPHINXTRAIN / "mllr_solve", "-meanfn", base / "means", "-varfn", base / "variances",
             "-outmllrfn", work / "mllr_matrix", "-accumdir", work / "accum_mllr"], log)
        run([SPHINXTRAIN / "mllr_transform", "-inmeanfn", base / "means",
             "-outmeanfn", work / "means_mllr", "-mllrmat", work / "mllr_matrix"], log)
        shutil.copy(work / "means_mllr", base / "means")
    run([*bw, "-accumdir", work / "accum"], log)
    print(f"bw done in {time.perf_counter() - t0:.0f} s", flush=True)

    new = work / "model"
    shutil.copytree(base, new)
    # The stock weights go down to 1e-7: a floor of 1e-8 keeps them (the sendump round trip
    # of the stock model is then exact), where the tools' default 1e-5 would raise them.
    run([SPHINXTRAIN / "map_adapt", *model, "-ts2cbfn", ".ptm.", "-accumdir", work / "accum",
         "-mwfloor", "1e-8",
         "-mapmeanfn", new / "means", "-mapvarfn", new / "variances",
         "-mapmixwfn", new / "mixture_weights", "-maptmatfn", new / "transition_matrices"], log)
    run([SPHINXTRAIN / "mk_s2sendump", "-pocketsphinx", "yes", "-mwfloor", "1e-8",
         "-moddeffn", base / "mdef.txt",
         "-mixwfn", new / "mixture_weights", "-sendumpfn", new / "sendump"], log)
    # Only the adapted parameters are kept: the model definition, front end and fillers stay
    # the bundled model's (clusterspace.pilot.speech.acoustic_model_options).
    out.mkdir(parents=True, exist_ok=True)
    for f in ADAPTED_FILES:
        shutil.copy(new / f, out / f)
    size = sum((out / f).stat().st_size for f in ADAPTED_FILES)
    print(f"adapted model in {out} ({size / 1e6:.1f} MB), {time.perf_counter() - t0:.0f} s; "
          f"work files in {work}")


if __name__ == "__main__":
    main()
