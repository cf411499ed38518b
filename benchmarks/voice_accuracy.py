"""How well the pilot station hears spoken commands: accuracy and e-stop recall, synthesized.

Synthesizes a set of commands offline with espeak-ng at several voices and speeds, adds white
Gaussian noise at several signal-to-noise ratios (seeded), streams each clip through the
station's own recognition path (:meth:`SpeechRecognizer.transcribe`: the endpointer, then
PocketSphinx constrained by the cluster's JSGF command grammar) and compares what was heard
with what was said, as commands (the parsed kind, number, variable, direction...; "meter" and
"meters" are the same command). A clip counts as correct only when exactly one utterance was
heard and it is the command said.

E-stop figures, per noise level:

- stop recall: stop clips ("stop", "emergency stop") on which a stop was heard (the station
  latches the e-stop on any utterance heard as stop);
- missed-stop rate: 1 - recall;
- false-stop rate: non-stop clips, and clips of noise alone, on which a stop was heard.

Baseline in the same run: the clean condition. Prints a table and writes ``voice_accuracy.json``
(or the path given).

    PYTHONPATH=src python benchmarks/voice_accuracy.py [--out voice_accuracy.json] [--quick]
        [--voices en-us,en+f3] [--speeds 150,190] [--noise clean,20,10,5] [--denoise]
        [--set dev] [--espeak-variant] [--model stock|adapted] [--model-dir DIR]

``--model adapted`` decodes with the acoustic model ``scripts/voice_adapt.py`` builds (MAP
adaptation on espeak-ng voices other than the test and held-out ones, in noise; bundled as
``clusterspace.pilot.speech.ADAPTED_MODEL``, or ``--model-dir``) and the recognizer settings
chosen for it (``ADAPTED_SETTINGS``: ``--lead`` 0.3 s, ``--endpointer-ratio`` 0.5).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import clusterspace as cs
from clusterspace.pilot.language import parse_command
from clusterspace.pilot.speech import (
    ADAPTED_SETTINGS,
    ESPEAK_VARIANT_OPTIONS,
    SpeechRecognizer,
    add_noise,
    load_pronunciations,
    synthesize,
)

COMMANDS = [
    "move north five meters", "move west twelve meters", "go east two point five meters",
    "move forward three meters", "go back seven meters", "turn to heading ninety",
    "turn to heading minus forty five", "turn left thirty degrees", "turn right fifteen degrees",
    "stretch p to twelve", "set q to eight", "set beta to minus sixty", "stretch p to twenty",
    "make the triangle wider", "make the triangle smaller", "form a line", "form a triangle",
    "follow the circle", "hold", "hold position", "pause", "resume", "yes", "cancel",
]
STOPS = ["stop", "emergency stop"]
VOICES = ["en-us", "en+f3"]
SPEEDS = [150, 190]
#: The development set: other voices, speeds and sentences, for choosing and tuning changes
#: (and the only speech the acoustic model is adapted on); the set above is the test set,
#: decoded only to report a change chosen here.
DEV_COMMANDS = [
    "move south four meters", "go west six meters", "move east one point five meters",
    "go forward ten meters", "move backward two meters", "go left three meters",
    "turn heading one hundred eighty", "change heading to minus ninety",
    "turn to heading thirty", "turn right forty five degrees", "turn left ninety degrees",
    "set q to eighty", "stretch q to nine", "set p to fourteen", "change beta to seventy",
    "set beta to minus forty", "make the cluster bigger", "make the triangle narrower",
    "form line", "form a triangle", "follow the path", "hold here", "pause", "resume",
    "confirm", "no",
]
DEV_VOICES = ["en-us+m3", "en-gb", "en-us+f4"]
DEV_SPEEDS = [140, 175]
NOISE = ["clean", "20", "10", "5"]  # SNR in dB
#: Seconds of noise alone per noise-only clip.
NOISE_ONLY_SECONDS = 3.0


def key(text: str, cluster) -> tuple | None:
    """A command as the tuple of what it means, or None if it is not one."""
    try:
        c = parse_command(text, cluster)
    except ValueError:
        return None
    return (c.kind, c.number, c.var, c.dir, c.noun, c.how, c.shape)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="voice_accuracy.json")
    ap.add_argument("--quick", action="store_true",
                    help="one voice, one speed, fewer commands (a smoke run)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--voices", default=",".join(VOICES), help="espeak-ng voices, comma separated")
    ap.add_argument("--speeds", default=",".join(map(str, SPEEDS)),
                    help="words per minute, comma separated")
    ap.add_argument("--noise", default=",".join(NOISE),
                    help="noise levels: 'clean' or an SNR in dB, comma separated")
    ap.add_argument("--noise-only", type=int, default=5,
                    help="clips of noise alone per noisy level (false stops from noise)")
    ap.add_argument("--espeak-variant", action="store_true",
                    help="espeak-ng's pronunciations as alternates and seeded dither")
    ap.add_argument("--set", choices=["test", "dev"], default="test",
                    help="the test set (reported) or the development set (for tuning)")
    ap.add_argument("--denoise", action="store_true",
                    help="spectral subtraction before decoding (SpeechRecognizer(denoise=True))")
    ap.add_argument("--model", choices=["stock", "adapted"], default="stock",
                    help="PocketSphinx's English acoustic model, or the one adapted to "
                         "espeak-ng speech by scripts/voice_adapt.py")
    ap.add_argument("--model-dir", default=None,
                    help="the adapted model's directory (default: voice_adapt.py's output)")
    ap.add_argument("--lead", type=float, default=None,
                    help="seconds of audio before the endpointer's start decoded with each "
                         "utterance (SpeechRecognizer(lead=...); default 0, or the adapted "
                         "recognizer's)")
    ap.add_argument("--endpointer-ratio", type=float, default=None,
                    help="fraction of the endpointer's window that must be voiced to open "
                         "(PocketSphinx's default 0.9, or the adapted recognizer's)")
    args = ap.parse_args()
    cluster = cs.cluster("triangle3")
    # --model adapted: the adapted model with the recognizer settings chosen for it.
    common = {**ADAPTED_SETTINGS} if args.model == "adapted" else {}
    if args.model == "adapted" and args.model_dir:
        common["acoustic_model"] = args.model_dir
    if args.lead is not None:
        common["lead"] = args.lead
    if args.endpointer_ratio is not None:
        common["endpointer"] = {"ratio": args.endpointer_ratio}
    common["denoise"] = args.denoise
    model = common.get("acoustic_model")
    if args.espeak_variant:  # the variant tried and not adopted (docs/voice.md)
        rec = SpeechRecognizer(cluster, options=ESPEAK_VARIANT_OPTIONS,
                               pronunciations=load_pronunciations(), **common)
    else:
        rec = SpeechRecognizer(cluster, **common)
    voices = args.voices.split(",")
    speeds = [int(x) for x in args.speeds.split(",")]
    levels = [None if x == "clean" else float(x) for x in args.noise.split(",")]
    commands = COMMANDS
    if args.set == "dev":
        voices = DEV_VOICES if args.voices == ",".join(VOICES) else voices
        speeds = DEV_SPEEDS if args.speeds == ",".join(map(str, SPEEDS)) else speeds
        commands = DEV_COMMANDS
    if args.quick:
        voices, speeds, commands = voices[:1], [160], commands[::4]
    # The development set's noise comes from another seed than the test set's.
    seed = args.seed + (1000 if args.set == "dev" else 0)
    rng = np.random.default_rng([seed, *(0 if x is None else int(x) for x in levels)])
    clips = [(text, v, s, synthesize(text, v, s)) for v in voices for s in speeds
             for text in [*commands, *STOPS]]
    rows = []
    misses: list[dict] = []
    t0 = time.perf_counter()
    audio_seconds = 0.0
    for snr in levels:
        label = "clean" if snr is None else f"{snr:g} dB"
        ok = n_cmd = stop_hit = n_stop = false_stop = n_nonstop = nothing = 0
        by_voice: dict[str, list[int]] = {v: [0, 0] for v in voices}
        for text, v, s, pcm in clips:
            x = add_noise(pcm, snr, rng)
            audio_seconds += len(x) / 16000
            heard = rec.transcribe(x)
            keys = [key(h, cluster) for h in heard]
            heard_stop = any(k is not None and k[0] == "stop" for k in keys)
            want = key(text, cluster)
            good = len(keys) == 1 and keys[0] == want
            if text in STOPS:
                n_stop += 1
                stop_hit += heard_stop
            else:
                n_nonstop += 1
                false_stop += heard_stop
            n_cmd += 1
            ok += good
            by_voice[v][0] += good
            by_voice[v][1] += 1
            nothing += not heard
            if not good:
                misses.append({"noise": label, "voice": v, "speed": s, "said": text,
                               "heard": heard})
        noise_false = 0
        n_noise = 0 if snr is None else args.noise_only
        ref = np.asarray(clips[0][3], dtype=float)
        loud = ref[np.abs(ref) > 327.0]
        for _ in range(n_noise):  # noise alone, as loud as the noise added to the clips
            sigma = np.sqrt(np.mean(loud**2) / 10 ** (snr / 10.0))
            x = np.clip(rng.normal(0.0, sigma, int(NOISE_ONLY_SECONDS * 16000)), -32768,
                        32767).astype(np.int16)
            heard = rec.transcribe(x)
            noise_false += any((k := key(h, cluster)) is not None and k[0] == "stop"
                               for h in heard)
        rows.append({
            "noise": label, "snr_db": snr, "clips": n_cmd,
            "command_accuracy": ok / n_cmd,
            # A wrong command proposed (read back) vs no whole command heard at all.
            "misheard_rate": (n_cmd - ok - nothing) / n_cmd, "nothing_heard_rate": nothing / n_cmd,
            "stop_recall": stop_hit / n_stop, "missed_stop_rate": 1 - stop_hit / n_stop,
            "false_stop_rate": false_stop / n_nonstop, "stop_clips": n_stop,
            "noise_only_clips": n_noise,
            "noise_only_false_stops": noise_false,
            "accuracy_by_voice": {v: a / n for v, (a, n) in by_voice.items()},
        })
    wall = time.perf_counter() - t0
    print(f"{'noise':>8} {'clips':>6} {'command acc':>12} {'misheard':>9} {'nothing':>8} "
          f"{'stop recall':>12} "
          f"{'missed stop':>12} {'false stop':>11} {'noise-only stops':>17}")
    for r in rows:
        print(f"{r['noise']:>8} {r['clips']:>6} {r['command_accuracy']:>12.1%} "
              f"{r['misheard_rate']:>9.1%} {r['nothing_heard_rate']:>8.1%} "
              f"{r['stop_recall']:>12.1%} {r['missed_stop_rate']:>12.1%} "
              f"{r['false_stop_rate']:>11.1%} "
              f"{r['noise_only_false_stops']:>8}/{r['noise_only_clips']}")
    print(f"voices {voices}, speeds {speeds} wpm, {len(commands)} commands + {len(STOPS)} stop "
          f"phrases; {audio_seconds:.0f} s of audio decoded in {wall:.0f} s "
          f"({audio_seconds / wall:.1f}x real time)")
    for r in rows:
        print(f"{r['noise']:>8} accuracy by voice: " + ", ".join(
            f"{v} {a:.1%}" for v, a in r["accuracy_by_voice"].items()))
    out = {"set": args.set, "cluster": cluster.name,
           "front_end": "spectral subtraction" if args.denoise else "raw",
           "recognizer": "espeak variant" if args.espeak_variant else "default",
           "acoustic_model": str(model or "stock"), "lead_seconds": common.get("lead", 0.0),
           "endpointer": common.get("endpointer"),
           "voices": voices, "speeds_wpm": speeds,
           "commands": commands, "stops": STOPS, "seed": args.seed, "conditions": rows,
           "audio_seconds": audio_seconds, "wall_seconds": wall, "misses": misses}
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
