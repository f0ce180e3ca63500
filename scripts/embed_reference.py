#!/usr/bin/env python3
"""Reference sentence embeddings and speed from sentence-transformers (PyTorch, CPU).

Two subcommands:

- `fixture`: the vectors `tests/embed_reference.rs` checks the Rust embedder against.
- `bench`: sentences per second for given batch sizes and thread counts, printed as JSON
  lines; `benches/embed.rs` runs it to report candle's speed as a ratio to this one.

The Rust embedder (`retask::engine::embed::BertEmbedder`) must reproduce what
sentence-transformers computes from the same model files: tokenise (truncating at the
model's maximum length), run BERT, mean-pool over the attention mask, L2-normalise. This
script computes those vectors once, for a fixed list of varied sentences, and writes them as a
JSON fixture that the test compares against (cosine >= 0.999 per sentence).

Re-run it after changing the sentence list or the model:

    python3 -m pip install torch sentence-transformers
    cargo run --release -- models pull all-minilm-l6-v2
    MODEL_DIR=~/.cache/retask/models/all-minilm-l6-v2   # the path `retask models list` shows
    python3 scripts/embed_reference.py fixture "$MODEL_DIR" \
        --model-id all-minilm-l6-v2 \
        --out tests/fixtures/embed/all-minilm-l6-v2.json

Use the directory the model store installs, so both sides read the same files:
`model.safetensors`, `tokenizer.json`, `config.json`, plus sentence-transformers'
`sentence_bert_config.json` and `1_Pooling/config.json` if the store installs those. Without
`sentence_bert_config.json` both sides truncate at the model's `max_position_embeddings`
(512 for MiniLM) instead of the 256 that file declares; the fixture records which limit it was
made with and the test checks the Rust side agrees.
"""

import argparse
import json
import sys

# Varied on purpose: GoalStep step descriptions (the real workload), sub-step style text,
# goal descriptions and categories, a serialised scene graph, casing, punctuation, digits,
# accents, CJK, emoji (unknown to the WordPiece vocabulary), whitespace oddities, an empty
# string, and one text longer than the model's maximum length, which must be truncated the
# same way on both sides.
SENTENCES = [
    "Flip the pancake in the pan",
    "Add more milk to the milk in the pan",
    "Serve pan seared steak",
    "wash cooking pot in the kitchen sink",
    "Add cooking oil to a heated pan ",
    " Add sliced mushrooms into the pan",
    "Roll dough with a rolling pin",
    "Turn on stove pot",
    "Regulate cooker heat.",
    "Scoop batter into piping bag",
    "Cut Negi onion",
    "Remove cookies from oven",
    "Stirring the spagetti",
    "Slice orange",
    "take out pack of rice from the oven",
    "removes chocolate milk from microwave",
    "Refrigerate the unused onion",
    "fries the dough until the edges start to turns brown",
    "Add brown butter to mixture in the pan.\n",
    "Boil water",
    "Kneads the dough with the mixer.",
    "Makes the bread",
    "COOKING:MAKE_BREAD",
    "Make baked goods: Knead the dough in a dough mixer",
    "adds the flour; removes the dough",
    "Goal: Makes tomato and egg stir-fry. Category: COOKING:MAKE_STIR_FRY. "
    "Steps: crack eggs into bowl; whisk eggs; slice tomatoes; heat oil in wok.",
    "knife (id 3): on cutting_board, clean -> used; tomato (id 7): whole -> sliced",
    "scene: kitchen_counter has [cutting_board, knife, bowl]; fridge has [milk, eggs, butter]",
    "PUT THE LAUNDRY IN THE WASHING MACHINE",
    "put the laundry in the washing machine",
    "Fold the T-shirts, then stack them on the bed!",
    "Is the oven pre-heated to 180°C (350°F)?",
    "Add 2 cups of flour, 1 tsp salt and 3/4 cup of water.",
    "Measure 250 ml of milk.",
    "Crème brûlée with café au lait",
    "Jalapeño, piñata, naïve façade",
    "煎饼 and 豆浆 for breakfast",
    "お茶を入れる",
    "Bake the cake 🎂 for 30 minutes ⏲️",
    "   lots   of    internal     spaces   ",
    "tab\tseparated\twords",
    "",
    "a",
    "Chop",
    "The quick brown fox jumps over the lazy dog.",
    "Talks with a friend while eating lunch at the dining table",
    "Washes the dishes, dries them with a towel and puts them back in the cupboard.",
    "Check messages on the phone",
    "Vacuum the living room carpet",
    "Water the plants on the balcony",
    # Longer than 512 WordPiece tokens: both implementations must truncate at the maximum.
    " ".join(
        ["Stir the sauce slowly while adding grated parmesan, black pepper and a pinch of salt."]
        * 40
    ),
]


def write_fixture(args) -> int:
    import numpy as np
    import sentence_transformers
    import torch
    from sentence_transformers import SentenceTransformer

    model = SentenceTransformer(args.model_dir, device="cpu")
    # Without modules.json (the store installs only the files it needs) sentence-transformers
    # builds a default pipeline and ignores sentence_bert_config.json; apply it as the full
    # hub repository would.
    import os
    sbert_config = os.path.join(args.model_dir, "sentence_bert_config.json")
    if os.path.exists(sbert_config):
        with open(sbert_config) as f:
            model.max_seq_length = json.load(f)["max_seq_length"]
    vectors = model.encode(
        SENTENCES, batch_size=16, convert_to_numpy=True, normalize_embeddings=True
    ).astype(np.float32)
    token_counts = [
        len(ids)
        for ids in model.tokenizer(SENTENCES, truncation=True, max_length=model.max_seq_length)["input_ids"]
    ]

    fixture = {
        "model_id": args.model_id,
        "generator": f"sentence-transformers {sentence_transformers.__version__}, torch {torch.__version__}",
        "max_seq_length": model.max_seq_length,
        "dim": int(vectors.shape[1]),
        "sentences": SENTENCES,
        "token_counts": token_counts,
        # Seven significant digits keep the fixture readable; the rounding moves a unit
        # vector's cosine with itself by less than 1e-6.
        "vectors": [[float(f"{x:.7g}") for x in row] for row in vectors],
    }
    with open(args.out, "w", encoding="utf-8") as out:
        json.dump(fixture, out, ensure_ascii=False, indent=None)
        out.write("\n")
    print(f"wrote {len(SENTENCES)} vectors of dim {vectors.shape[1]} to {args.out}", file=sys.stderr)
    return 0


def bench(args) -> int:
    import time

    import torch
    from sentence_transformers import SentenceTransformer

    with open(args.sentences, encoding="utf-8") as lines:
        sentences = [line.rstrip("\n") for line in lines if line.strip()]
    model = SentenceTransformer(args.model_dir, device="cpu")
    # Without modules.json (the store installs only the files it needs) sentence-transformers
    # builds a default pipeline and ignores sentence_bert_config.json; apply it as the full
    # hub repository would.
    import os
    sbert_config = os.path.join(args.model_dir, "sentence_bert_config.json")
    if os.path.exists(sbert_config):
        with open(sbert_config) as f:
            model.max_seq_length = json.load(f)["max_seq_length"]
    for threads in args.threads:
        torch.set_num_threads(threads)
        for batch in args.batch:
            texts = [sentences[i % len(sentences)] for i in range(batch)]
            for _ in range(2):  # warm-up: first calls allocate and pick kernels
                model.encode(texts, batch_size=batch, convert_to_numpy=True, normalize_embeddings=True)
            calls, start = 0, time.perf_counter()
            while calls < 3 or time.perf_counter() - start < args.seconds:
                model.encode(texts, batch_size=batch, convert_to_numpy=True, normalize_embeddings=True)
                calls += 1
            elapsed = time.perf_counter() - start
            print(json.dumps({"threads": threads, "batch": batch, "sentences_per_s": calls * batch / elapsed}), flush=True)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    fixture = commands.add_parser("fixture", help="write the reference-vector fixture")
    fixture.add_argument("model_dir", help="directory with model.safetensors, tokenizer.json, config.json")
    fixture.add_argument("--model-id", required=True, help="model id recorded in the fixture")
    fixture.add_argument("--out", required=True, help="fixture path to write (JSON)")
    speed = commands.add_parser("bench", help="print sentences/s as JSON lines")
    speed.add_argument("model_dir")
    speed.add_argument("--sentences", required=True, help="text file, one sentence a line, cycled to fill batches")
    speed.add_argument("--batch", type=int, nargs="+", default=[1, 8, 32, 128])
    speed.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    speed.add_argument("--seconds", type=float, default=2.0, help="minimum timed seconds per point")
    args = parser.parse_args()
    return write_fixture(args) if args.command == "fixture" else bench(args)


if __name__ == "__main__":
    sys.exit(main())
