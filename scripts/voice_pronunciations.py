"""Write the recognizer's extra pronunciations: the grammar's words as espeak-ng says them.

PocketSphinx's dictionary (CMUdict) spells American pronunciations; espeak-ng's British
voices drop the r after vowels ("meter" M IY T AH, "four" F AO) and its American ones flap
t ("eighty" EY D IY). Each word of every built-in cluster's command grammar is phonemized by
espeak-ng (``--ipa``) with an American and a British voice, mapped to the CMU phone set, and
every spelling the dictionary lacks is written to ``src/clusterspace/pilot/pronunciations.txt``
(``word PHONES``, one a line), which
``SpeechRecognizer(cluster, pronunciations=load_pronunciations())`` adds as alternate
pronunciations (not by default: docs/voice.md says why).
Needs espeak-ng (Debian package) and the ``voice`` extra.

    PYTHONPATH=src python scripts/voice_pronunciations.py
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import clusterspace as cs
from clusterspace.pilot.language import jsgf_grammar

OUT = Path(__file__).resolve().parents[1] / "src/clusterspace/pilot/pronunciations.txt"
VOICES = ["en-us", "en-gb"]
# IPA (as espeak-ng writes it) to CMU phones; two-character symbols are matched first.
IPA2 = {"eɪ": "EY", "aɪ": "AY", "aʊ": "AW", "oʊ": "OW", "əʊ": "OW", "ɔɪ": "OY", "tʃ": "CH",
        "dʒ": "JH", "ɪə": "IH AH", "eə": "EH", "ʊə": "UH", "iə": "IY AH", "ɑː": "AA",
        "ɔː": "AO", "uː": "UW", "iː": "IY", "ɜː": "ER", "aː": "AA", "oː": "AO", "n̩": "AH N",
        "l̩": "AH L"}
IPA1 = {"ɑ": "AA", "ɒ": "AA", "æ": "AE", "a": "AE", "ʌ": "AH", "ə": "AH", "ɐ": "AH",
        "ᵻ": "IH", "ɪ": "IH", "i": "IY", "ɛ": "EH", "e": "EH", "o": "OW", "ɔ": "AO", "u": "UW",
        "ʊ": "UH", "ɜ": "ER", "ɚ": "ER", "ɝ": "ER", "p": "P", "b": "B", "t": "T", "d": "D",
        "k": "K", "ɡ": "G", "g": "G", "f": "F", "v": "V", "θ": "TH", "ð": "DH", "s": "S",
        "z": "Z", "ʃ": "SH", "ʒ": "ZH", "h": "HH", "m": "M", "n": "N", "ŋ": "NG", "l": "L",
        "ɫ": "L", "ɹ": "R", "r": "R", "j": "Y", "w": "W", "ʍ": "W", "ɾ": "D", "x": "K"}
IGNORED = set("ˈˌː.ʔ-_ʲ\u0303'")


def cmu_phones(ipa: str) -> str:
    """espeak-ng's IPA for one word as CMU phones (``"nˈaɪnti"`` -> ``"N AY N T IY"``)."""
    out: list[str] = []
    i = 0
    while i < len(ipa):
        if ipa[i:i + 2] in IPA2:
            out.append(IPA2[ipa[i:i + 2]])
            i += 2
            continue
        ch = ipa[i]
        if ch in IPA1:
            out.append(IPA1[ch])
        elif not (ch in IGNORED or ch.isspace()):
            raise ValueError(f"IPA {ipa!r}: no CMU phone for {ch!r}")
        i += 1
    return " ".join(out)


def grammar_words() -> list[str]:
    """Every word any built-in cluster's command grammar can say."""
    words: set[str] = set()
    for name in cs.cluster_names():
        try:
            cluster = cs.cluster(name)
        except (TypeError, ValueError):  # a family that needs parameters (planar n=...)
            continue
        body = jsgf_grammar(cluster).split("\n", 3)[3]
        body = re.sub(r"<[^>]*>", " ", body)  # rule names are not words
        words |= set(re.findall(r"\b[a-z][a-z']*\b", body))
    words.discard("public")
    return sorted(words)


def main() -> None:
    from pocketsphinx import Config

    dictionary: dict[str, set[str]] = {}
    with open(Config()["dict"]) as f:
        for line in f:
            word, *phones = line.split()
            dictionary.setdefault(re.sub(r"\(\d+\)$", "", word), set()).add(" ".join(phones))
    lines = []
    for word in grammar_words():
        if word not in dictionary:
            continue
        seen = set(dictionary[word])
        for voice in VOICES:
            ipa = subprocess.run(["espeak-ng", "-q", "--ipa", "-v", voice, word],
                                 capture_output=True, text=True, check=True).stdout.strip()
            if len(ipa.split()) != 1:  # said as other words ("xi": "roman eleven")
                continue
            phones = cmu_phones(ipa)
            if phones not in seen:
                seen.add(phones)
                lines.append(f"{word} {phones}")
    OUT.write_text("# Written by scripts/voice_pronunciations.py: grammar words as espeak-ng "
                   "says them,\n# in CMU phones, where CMUdict lacks that spelling.\n"
                   + "\n".join(lines) + "\n")
    print(f"wrote {len(lines)} pronunciations to {OUT}")


if __name__ == "__main__":
    main()
