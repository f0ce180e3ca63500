#!/usr/bin/env python3
"""Carry a long sharded `retask eval` across machines that do not keep their disks.

A full run of the 600 pairs on one small machine takes days; when the machine running it is
replaced, what survives is what was committed. This script turns a committed snapshot back
into the shard directories a run resumes from, and turns shard directories into a snapshot.

  eval-continue.py split SNAPSHOT.jsonl.gz PREFIX N
      Seeds PREFIX-shard{K}ofN/results.jsonl (K = 1..N) with the snapshot's records, each
      record going to the shard that owns its pair (`--shard K/N`: pair i of
      data/pairs.jsonl goes to shard i mod N). Refuses to overwrite an existing file. Then
      run `retask eval --shard K/N --out PREFIX-shardKofN` on each: it skips what is there.

  eval-continue.py snapshot OUT RUN_JSON SHARD_DIR...
      Writes OUT/results.jsonl with the records of the longest prefix of pairs (in dataset
      order) for which every system of RUN_JSON has a record in some shard, and OUT/run.json
      from RUN_JSON with `pairs` set. The prefix makes the snapshot a well-defined subset (the
      first N pairs) rather than whichever pairs happened to finish. Then
      `retask eval summarize OUT` writes its summary.

Records are copied byte for byte; nothing is re-judged or re-keyed.
"""
import gzip
import json
import os
import sys

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")


def pair_order():
    path = os.path.join(ROOT, "data", "pairs.jsonl")
    with open(path) as f:
        return [json.loads(line)["pair_id"] for line in f if line.strip()]


def read_lines(path):
    opener = gzip.open if path.endswith(".gz") else open
    with opener(path, "rt") as f:
        for n, line in enumerate(f, 1):
            if not line.endswith("\n"):
                continue  # a torn last line: the run redoes that record
            if line.strip():
                try:
                    yield json.loads(line), line
                except json.JSONDecodeError as e:
                    sys.exit(f"{path}:{n}: not a JSON record ({e})")


def split(snapshot, prefix, count):
    count = int(count)
    index = {p: i for i, p in enumerate(pair_order())}
    outs = []
    for k in range(1, count + 1):
        d = f"{prefix}-shard{k}of{count}"
        os.makedirs(d, exist_ok=True)
        path = os.path.join(d, "results.jsonl")
        if os.path.exists(path):
            sys.exit(f"{path} exists; remove it first or resume from it as it is")
        outs.append(open(path, "w"))
    counts = [0] * count
    for record, line in read_lines(snapshot):
        pair = record["key"]["pair_id"]
        if pair not in index:
            sys.exit(f"{snapshot}: pair `{pair}` is not in data/pairs.jsonl")
        k = index[pair] % count
        outs[k].write(line)
        counts[k] += 1
    for f in outs:
        f.flush()
        os.fsync(f.fileno())
        f.close()
    for k, c in enumerate(counts, 1):
        print(f"{prefix}-shard{k}of{count}: {c} records")


def snapshot(out, run_json, *dirs):
    with open(run_json) as f:
        run = json.load(f)
    systems = set(run["systems"])
    by_pair = {}
    for d in dirs:
        for record, line in read_lines(os.path.join(d, "results.jsonl")):
            key = record["key"]
            by_pair.setdefault(key["pair_id"], {}).setdefault(key["system"], line)
    chosen = []
    for pair in pair_order():
        have = by_pair.get(pair, {})
        if not systems <= set(have):
            break
        chosen.append(pair)
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "results.jsonl"), "w") as f:
        for pair in chosen:
            for system in sorted(systems):
                f.write(by_pair[pair][system])
    run["pairs"] = len(chosen)
    with open(os.path.join(out, "run.json"), "w") as f:
        json.dump(run, f, indent=2)
    left = sum(len(v) for p, v in by_pair.items() if p not in set(chosen))
    print(f"{out}: the first {len(chosen)} pairs, {len(chosen) * len(systems)} records "
          f"({left} more records of later pairs left out)")


if __name__ == "__main__":
    commands = {"split": (split, 3), "snapshot": (snapshot, None)}
    if len(sys.argv) < 2 or sys.argv[1] not in commands:
        sys.exit(__doc__)
    function, arity = commands[sys.argv[1]]
    args = sys.argv[2:]
    if (arity is not None and len(args) != arity) or (arity is None and len(args) < 3):
        sys.exit(__doc__)
    function(*args)
