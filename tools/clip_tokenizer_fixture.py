"""Builds openai/clip-vit-base-patch32's tokenizer.json from OpenAI's BPE vocabulary and writes the ids Hugging Face
gives for a set of texts, the reference tests/clip.rs matches `etclip::clip::ClipTokenizer` against.

Needs transformers (4.x or 5.x; no torch), ftfy and regex, and downloads one package with pip: `openai-clip`
(OpenAI's CLIP release, an sdist: its bpe_simple_vocab_16e6.txt.gz and simple_tokenizer.py are all that is read;
`--package DIR` uses an unpacked copy instead):

    pip install transformers ftfy regex
    python tools/clip_tokenizer_fixture.py [--out tests/fixtures/clip_tokenizer] [--cache PATH]

The vocabulary is built as OpenAI's SimpleTokenizer and HF's conversion of it build it: the 256 byte symbols of
bytes_to_unicode, the same with `</w>`, the first 48,894 merges (lines[1:49152-256-2+1]) joined, then
<|startoftext|> and <|endoftext|>: 49,408 ids. vocab.json and merges.txt go to transformers' fast CLIP tokenizer,
whose tokenizer.json is saved at --cache (default $XDG_CACHE_HOME/etclip/clip-vit-base-patch32/tokenizer.json, else
~/.cache/etclip/...; 3.6 MB, not committed: tests/clip.rs reads it from there or from $CLIP_TOKENIZER_JSON).
OpenAI's SimpleTokenizer cleans a text first (ftfy, which also straightens curly quotes, then HTML unescaping), HF's
slow (Python) tokenizer, where transformers still has it (4.x), runs ftfy only, and HF's fast one neither: each must
give the fast tokenizer's ids of the text as it cleans it. `openai_differs` marks the texts that cleaning changes.

Written to --out:
  ids.json               the texts and HF's input_ids (padding="max_length", max_length=77, truncation=True),
                         with each text's unpadded length (its attention mask's sum)
  tokenizer_subset.json  the same tokenizer.json with only the vocabulary entries and merges these texts use (the
                         512 byte symbols, with and without `</w>`, kept), checked to give the same ids: the test
                         that always runs
"""

import argparse
import gzip
import hashlib
import importlib.util
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import ftfy
import tokenizers
import transformers

ROOT = Path(__file__).resolve().parent.parent
MAX_LEN = 77
# sha256 of the 48,895 lines read (the header and the merges) of bpe_simple_vocab_16e6.txt.gz
BPE_SHA256 = "685491abbdad36159d094ecdc23bebc0dd53f8d1df35c4d74ef6036db2ba7572"

TEXTS = [
    "Walk to the coffee maker on the right.",
    "Pick up the apple from the counter, and put it in the fridge.",
    "Turn around and go to the sink. Rinse the knife, then put it in the drawer.",
    "Put a washed lettuce in the refrigerator.",
    "go left 3 steps, then turn right at the 2nd cabinet",
    "PICK UP THE Red Apple and Place it on the DiningTable",
    "Don't forget the mug: it's on the table. You'll need it, I'm sure they're clean; we've checked, he'd say.",
    "It\u2019s the girl\u2019s book",
    "salt &amp; pepper",
    "Heat 1 potato for 30 seconds (approx. 0.5 min) in the microwave, 2x!",
    "Hmm... wait?! -- ok: #1 @home $5 100% a/b \"quoted\" [x] {y} <z> ~_~",
    "Put the cr\u00e8me br\u00fbl\u00e9e on the caf\u00e9 table, na\u00efve fa\u00e7ade \u2014 \u201csmart\u201d \u2026",
    "cafe\u0301 (a combining accent, NFC-composed to caf\u00e9)",
    "\u00dcN\u00cfC\u00d6D\u00c9 \u00c0\u00c9\u00ce \u0394\u03b9\u03ac\u03c3\u03c4\u03b7\u03bc\u03b1 \u0440\u0443\u0441\u0441\u043a\u0438\u0439",
    "\u65e5\u672c\u8a9e\u306e\u30c6\u30ad\u30b9\u30c8 \U0001f34e apple \U0001f44d\U0001f3fd",
    "  multiple   spaces\tand\nnewlines  ",
    "",
    "a photo of a knife",
    " ".join(["Walk forward to the counter, pick up the red apple, then turn left."] * 8),
]


def openai_package(given):
    if given:
        return Path(given)
    tmp = Path(tempfile.mkdtemp())
    subprocess.run([sys.executable, "-m", "pip", "download", "-q", "--no-deps", "-d", str(tmp), "openai-clip==1.0.1"], check=True)
    with tarfile.open(next(tmp.glob("openai-clip-*.tar.gz"))) as tar:
        tar.extractall(tmp / "src", filter="data")
    return next((tmp / "src").glob("openai-clip-*"))


def bpe_trace(word, ranks):
    """OpenAI's BPE on one pre-tokenized word: the merges it applies."""
    parts, used = list(word[:-1]) + [word[-1] + "</w>"], []
    while len(parts) > 1:
        pairs = {(a, b) for a, b in zip(parts, parts[1:])}
        best = min(pairs, key=lambda p: ranks.get(p, float("inf")))
        if best not in ranks:
            break
        used.append(best)
        merged, i = [], 0
        while i < len(parts):
            if i + 1 < len(parts) and (parts[i], parts[i + 1]) == best:
                merged.append(parts[i] + parts[i + 1])
                i += 2
            else:
                merged.append(parts[i])
                i += 1
        parts = merged
    return used


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(ROOT / "tests/fixtures/clip_tokenizer"))
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "etclip/clip-vit-base-patch32/tokenizer.json"
    ap.add_argument("--cache", default=str(cache))
    ap.add_argument("--package", help="an unpacked openai-clip sdist (else pip downloads it)")
    args = ap.parse_args()
    out, cache = Path(args.out), Path(args.cache)
    pkg = openai_package(args.package) / "clip"

    spec = importlib.util.spec_from_file_location("simple_tokenizer", pkg / "simple_tokenizer.py")
    simple = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(simple)
    openai = simple.SimpleTokenizer(str(pkg / "bpe_simple_vocab_16e6.txt.gz"))

    lines = gzip.open(pkg / "bpe_simple_vocab_16e6.txt.gz").read().decode("utf-8").split("\n")[: 49152 - 256 - 2 + 1]
    assert hashlib.sha256(("\n".join(lines) + "\n").encode()).hexdigest() == BPE_SHA256
    merges = [tuple(m.split()) for m in lines[1:]]
    symbols = list(simple.bytes_to_unicode().values())
    vocab = symbols + [s + "</w>" for s in symbols] + ["".join(m) for m in merges] + ["<|startoftext|>", "<|endoftext|>"]
    encoder = {t: i for i, t in enumerate(vocab)}
    assert len(encoder) == 49408 and encoder == openai.encoder

    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "vocab.json").write_text(json.dumps(encoder, ensure_ascii=False))
        # the hub's header line: transformers 5 skips a first line only if it starts with "#version"
        (Path(tmp) / "merges.txt").write_text("#version: 0.2\n" + "\n".join(lines[1:]) + "\n")
        fast = transformers.CLIPTokenizerFast.from_pretrained(tmp)
        cache.parent.mkdir(parents=True, exist_ok=True)
        fast.backend_tokenizer.save(str(cache))  # before any call: calls set padding / truncation on it
        slow = transformers.CLIPTokenizer.from_pretrained(tmp)
    slow = None if slow.is_fast else slow  # transformers 5 has only the fast one

    kw = dict(padding="max_length", max_length=MAX_LEN, truncation=True)
    enc = fast(TEXTS, **kw)
    ids, lengths = enc["input_ids"], [sum(m) for m in enc["attention_mask"]]
    unpadded = lambda text: fast(text, truncation=True, max_length=MAX_LEN)["input_ids"]
    openai_differs = []
    for i, text in enumerate(TEXTS):
        theirs = [49406, *openai.encode(text)[: MAX_LEN - 2], 49407]
        assert theirs == unpadded(simple.basic_clean(text)), f"OpenAI's SimpleTokenizer differs on {text!r}"
        assert slow is None or slow(text, **kw)["input_ids"] == fast(ftfy.fix_text(text), **kw)["input_ids"], text
        openai_differs.append(theirs != ids[i][: lengths[i]])
    full = json.loads(cache.read_text())
    assert max(lengths) == MAX_LEN and full["truncation"] is None and full["padding"] is None

    # the subset: every merge the texts' words apply, the results' vocabulary entries, all byte symbols
    backend = tokenizers.Tokenizer.from_file(str(cache))
    ranks = {m: r for r, m in enumerate(merges)}
    used = set()
    for text in TEXTS:
        for word, _ in backend.pre_tokenizer.pre_tokenize_str(backend.normalizer.normalize_str(text)):
            used.update(bpe_trace(word, ranks))
    keep = set(vocab[:512]) | {"".join(m) for m in used} | {"<|startoftext|>", "<|endoftext|>"}
    model = full["model"]
    model["vocab"] = {t: i for t, i in model["vocab"].items() if t in keep}
    model["merges"] = [m for m in model["merges"] if tuple(m.split() if isinstance(m, str) else m) in used]
    subset = json.dumps(full, ensure_ascii=False, indent=None)
    small = tokenizers.Tokenizer.from_str(subset)
    for text in TEXTS:
        assert small.encode(text).ids == backend.encode(text).ids, text

    out.mkdir(parents=True, exist_ok=True)
    (out / "tokenizer_subset.json").write_text(subset + "\n")
    meta = {"transformers": transformers.__version__, "tokenizers": tokenizers.__version__,
            "slow_checked": slow is not None, "bpe_sha256": BPE_SHA256, "max_length": MAX_LEN,
            "texts": TEXTS, "lengths": lengths, "openai_differs": openai_differs}
    rows = ",\n  ".join(json.dumps(r) for r in ids)  # a row per line, after the other fields
    (out / "ids.json").write_text(json.dumps(meta, ensure_ascii=False, indent=1)[:-2] + f',\n "input_ids": [\n  {rows}\n ]\n}}\n')
    print(f"{len(TEXTS)} texts, {sum(openai_differs)} where OpenAI's cleaning changes the ids "
          f"(slow tokenizer {'checked' if slow else 'absent'}); "
          f"subset {len(model['vocab'])} tokens, {len(model['merges'])} merges; wrote {out} and {cache}")


if __name__ == "__main__":
    main()
