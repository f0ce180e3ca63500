#!/usr/bin/env python3
"""Writes a next-token reference fixture for a GGUF model, computed by llama.cpp.

    scripts/llama-cpp-reference.py --server PATH/llama-server --model FILE.gguf --out FILE.json
    scripts/llama-cpp-reference.py --server ... --model ... --out FILE.json --tokenize
    scripts/llama-cpp-reference.py --server ... --model tiny-qwen2.gguf --out FILE.json --tiny

With `--tokenize` the fixture is llama.cpp's tokenization (BOS as the metadata says) of 270
strings: 220 GoalStep step descriptions from data/records.jsonl (every k-th of the distinct
ones, sorted) and 50 strings that stress a tokenizer (Unicode, whitespace runs, code, digits);
tests/it/engine_tokenizer.rs checks ours against it.

llama.cpp is the reference implementation of the GGUF formats and of these models' forward
passes (candle-transformers' Gemma 3, for one, gates its MLP with the wrong activation). The
script starts llama-server on 127.0.0.1 with the model, tokenizes each text with llama.cpp's own
tokenizer (BOS added as the model's metadata says), and for every prefix of each text asks for
one greedy token with `n_probs`: the server answers with the top-N tokens of a plain softmax of
the raw logits at the prefix's last position, independent of any sampler. The fixture holds the
tokens and, per position, those ids with their log-probabilities; tests/it/engine_reference.rs
compares our forward pass with it.

With `--tiny` the model is one of the tiny random-weight files of every architecture
(`cargo run --release --example tiny_gguf -- DIR` writes them; tests/it/support/tiny_gguf.rs):
the texts are five short ones for their small byte-fallback vocabulary, and for each text the
fixture also holds llama.cpp's greedy continuation of it (16 tokens, with the top-10 at every
step, so a test can tell a clear choice from a near tie); tests/it/engine_archs.rs compares
ours with it.

Standard library only. `scripts/llama-cpp.sh llama-server` builds the server.
"""

import argparse
import hashlib
import json
import os
import socket
import subprocess
import sys
import time
import urllib.request

TEXTS = [
    "To make a cup of tea, boil water in a kettle, put a tea bag in a mug, and pour the hot "
    "water over it.",
    "Chop the onions on the cutting board, then fry them in the pan with a little oil until "
    "they are golden.",
]
TOP = 10

# For the tiny models: words their vocabulary merges, digits, punctuation, capitals and
# multi-byte characters it has only as bytes, tabs, newlines and indentation.
TINY_TEXTS = [
    "hello world",
    "To make tea, boil the water and pour it into a cup.",
    "The quick brown fox jumps over 12 lazy dogs!",
    "Cr\u00e8me br\u00fbl\u00e9e\tand na\u00efve caf\u00e9\n",
    "def f(x):\n    return x * 2",
]
CONTINUATION = 16

# Strings a tokenizer gets wrong first: leading/trailing/repeated whitespace, tabs and newlines,
# accents and other scripts, emoji (multi-byte, some outside the BMP), digits and code.
STRESS = [
    "", " ", "  ", "\n", "\n\n\n", "\t", " \t \n ", "a", " a", "a ", "  two  spaces  ",
    "Hello, world!", "HELLO WORLD", "hello\nworld", "line one\r\nline two", "tab\tseparated\tvalues",
    "Crème brûlée à la française", "jalapeño piñata", "naïve café", "Größe Straße",
    "日本語のテキスト", "中文文本测试", "한국어 텍스트", "Русский текст", "العربية",
    "emoji 🍳🥚🔥", "👩‍🍳 cooks", "🇯🇵 flag", "math: ∑ x² ≤ ∞", "quotes “curly” ‘single’",
    "3.14159", "1,000,000", "2026-12-16", "0x1F600", "12 eggs and 3 cups",
    "fn main() { println!(\"hi\"); }", "for i in range(10):\n    print(i)",
    "<html><body>x</body></html>", "{\"key\": [1, 2, 3]}", "a_b_c d-e-f g.h.i",
    "C++ and C# and F#", "snake_case camelCase PascalCase", "path/to/file.txt", "user@example.com",
    "https://example.com/a?b=c&d=e", "...!!!???", "—–-", "(parentheses) [brackets] {braces}",
    "    indented four", "trailing newline\n",
]


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def post(base, path, body):
    req = urllib.request.Request(
        base + path,
        data=json.dumps(body).encode(),
        headers={"Content-Type": "application/json"},
    )
    with urllib.request.urlopen(req, timeout=120) as r:
        return json.load(r)


def completion(base, body):
    """/completion, asked again when the reply lacks the probabilities (seen on the first
    request after start-up)."""
    for _ in range(3):
        reply = post(base, "/completion", body)
        if reply.get("completion_probabilities"):
            return reply
    sys.exit(f"llama-server answered without completion_probabilities: {reply}")


def wait_healthy(base, proc):
    deadline = time.time() + 120
    while time.time() < deadline:
        if proc.poll() is not None:
            sys.exit(f"llama-server exited with {proc.returncode} before it was ready")
        try:
            with urllib.request.urlopen(base + "/health", timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        time.sleep(0.3)
    sys.exit("llama-server did not become healthy within 120 s")


def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--server", required=True, help="llama-server binary")
    ap.add_argument("--model", required=True, help="GGUF file")
    ap.add_argument("--out", required=True, help="fixture to write (JSON)")
    ap.add_argument("--tokenize", action="store_true",
                    help="write llama.cpp's tokenization of 270 strings instead")
    ap.add_argument("--tiny", action="store_true",
                    help="a tiny model: short texts, and greedy continuations of each")
    args = ap.parse_args()

    port = free_port()
    base = f"http://127.0.0.1:{port}"
    proc = subprocess.Popen(
        [args.server, "-m", args.model, "--host", "127.0.0.1", "--port", str(port),
         "-c", "512", "-np", "1", "-t", "1" if args.tiny else str(os.cpu_count() or 2),
         "--no-warmup"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        wait_healthy(base, proc)
        if args.tokenize:
            write_tokenization(base, args)
            return
        cases = []
        for text in (TINY_TEXTS if args.tiny else TEXTS):
            tokens = post(base, "/tokenize", {"content": text, "add_special": True})["tokens"]
            positions = []
            for k in range(1, len(tokens)):
                reply = completion(base, {
                    "prompt": tokens[:k],
                    "n_predict": 1,
                    "n_probs": TOP,
                    "temperature": 0,
                    "cache_prompt": True,
                    "post_sampling_probs": False,
                })
                top = reply["completion_probabilities"][0]["top_logprobs"]
                positions.append({
                    "ids": [t["id"] for t in top],
                    "logprobs": [t["logprob"] for t in top],
                })
            case = {"text": text, "tokens": tokens, "next": positions}
            if args.tiny:
                case["greedy"] = greedy(base, tokens)
            cases.append(case)
    finally:
        proc.terminate()
        proc.wait(timeout=30)

    fixture = {
        "about": "next-token top-10 log-probabilities (softmax of raw logits) from llama.cpp's "
                 "llama-server, by scripts/llama-cpp-reference.py",
        "model_file": os.path.basename(args.model),
        "model_sha256": sha256(args.model),
        "llama_cpp": "llama-cpp-python 0.3.36 sdist (ggml-org/llama.cpp@0c1e57098), CPU build",
        "cases": cases,
    }
    if args.tiny:
        fixture["about"] += " --tiny, with greedy continuations of each text"
        fixture["recorded_with"] = (
            "scripts/llama-cpp-reference.py --tiny --server llama-server "
            f"--model {os.path.basename(args.model)} --out {os.path.basename(args.out)}")
    with open(args.out, "w") as f:
        # The tiny fixtures: one line per case, not one per number, and log-probabilities to
        # 1e-6 (a thousandth of the closest agreement the test expects).
        if args.tiny:
            for c in cases:
                for n in c["next"] + c["greedy"]["next"]:
                    n["logprobs"] = [round(x, 6) for x in n["logprobs"]]
            f.write(json.dumps({k: v for k, v in fixture.items() if k != "cases"},
                               indent=1)[:-2])
            f.write(',\n "cases": [\n')
            f.write(",\n".join("  " + json.dumps(c) for c in cases))
            f.write("\n ]\n}")
        else:
            json.dump(fixture, f, indent=1)
        f.write("\n")
    print(f"wrote {args.out}: {sum(len(c['next']) for c in cases)} positions")


def greedy(base, tokens):
    """llama.cpp's greedy continuation of `tokens`: the ids it picks and, per step, the top-10
    before sampling. It stops early at an end-of-generation token, as a generator does."""
    reply = completion(base, {
        "prompt": tokens,
        "n_predict": CONTINUATION,
        "n_probs": TOP,
        "temperature": 0,
        "cache_prompt": False,
        "post_sampling_probs": False,
    })
    steps = reply["completion_probabilities"]
    return {
        "ids": [s["id"] for s in steps],
        "next": [{"ids": [t["id"] for t in s["top_logprobs"]],
                  "logprobs": [t["logprob"] for t in s["top_logprobs"]]} for s in steps],
    }


def tokenization_strings():
    root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
    steps = set()
    with open(os.path.join(root, "data", "records.jsonl"), encoding="utf-8") as f:
        for line in f:
            for step in json.loads(line)["steps"]:
                steps.add(step["description"])
    steps = sorted(steps)
    every = max(1, len(steps) // 220)
    return steps[::every][:220] + STRESS


def write_tokenization(base, args):
    cases = []
    for text in tokenization_strings():
        tokens = post(base, "/tokenize", {"content": text, "add_special": True})["tokens"]
        cases.append({"text": text, "tokens": tokens})
    fixture = {
        "about": "llama.cpp's tokenization (add_special: BOS as the metadata says) of GoalStep "
                 "step descriptions and stress strings, by scripts/llama-cpp-reference.py "
                 "--tokenize",
        "model_file": os.path.basename(args.model),
        "model_sha256": sha256(args.model),
        "llama_cpp": "llama-cpp-python 0.3.36 sdist (ggml-org/llama.cpp@0c1e57098), CPU build",
        "cases": cases,
    }
    with open(args.out, "w", encoding="utf-8") as f:
        json.dump(fixture, f, indent=1, ensure_ascii=False)
        f.write("\n")
    print(f"wrote {args.out}: {len(cases)} strings")


if __name__ == "__main__":
    main()
