#!/usr/bin/env python3
"""Print an eval run's transfers for hand labelling, without the judge's verdicts.

    scripts/label-view.py RUN_DIR/results.jsonl [--retask BIN] [--data data] [--pair ID]... > to-read.txt

For each pair: the source video's goal, S, the target kitchen G_t (every object with its
place and state), then each system's performed steps with their object ids, and the
executor's first failure. The record's `verdict` is never printed, so a labeller following
results/labels/GUIDELINE.md can read a transfer before seeing what the judge said. Each
system's block starts with one JSON line, ready to paste into a label: the record's key and the
fingerprint of the S_t shown (`sequence_sha256`, as `retask` computes it: another build's run
of the same key may write another S_t, which the label then does not describe).

    scripts/label-view.py RUN_DIR/results.jsonl --stamp LABELS.jsonl

adds the fingerprint of the run's record to each label of LABELS.jsonl that has none (for
labels written from that run before labels carried one) and rewrites the file.
"""

import argparse
import hashlib
import json
import os
import subprocess
import sys
from collections import OrderedDict
from pathlib import Path


def read_jsonl(path):
    with open(path, encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]


def scene_lines(scene):
    places = {}
    for edge in scene.get("edges", []):
        places.setdefault(edge["from"], []).append(f'{edge["relation"]} {edge["to"]}')
    lines = []
    for node in scene["nodes"]:
        where = "; ".join(places.get(node["id"], [])) or "-"
        lines.append(f'  {node["id"]:<24} {node["category"]:<10} {node["initial_state"]:<12} {where}')
    return lines


def executor_line(execution):
    """The executor's verdict on the plan: executable steps and the first failure."""
    steps = execution.get("steps", [])
    good = sum(1 for step in steps if step.get("executable"))
    for step in steps:
        findings = list(step.get("findings", []))
        findings += [p["finding"] for p in step.get("primitives", []) if p.get("finding")]
        for finding in findings:
            return (f'{good} of {len(steps)} steps executable; first finding at step '
                    f'{step["step"]}: {finding["kind"]}: {finding["message"]}')
    if not execution.get("executable", False):
        return f"{good} of {len(steps)} steps executable"
    return f"executable ({len(steps)} steps)"


def fingerprint(record):
    """sha256 of the record's S_t, one `decision \\t text \\t objects \\n` line per step
    (retask::eval::labels::sequence_fingerprint)."""
    if record.get("baseline"):
        steps = record["baseline"]["steps"]
    elif record.get("transfer"):
        steps = record["transfer"]["target_sequence"]["steps"]
    else:
        return None
    text = "".join(f'{s["decision"]}\t{s["text"]}\t{",".join(s["objects"])}\n' for s in steps)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def key_line(record):
    line = {"key": record["key"]}
    if fingerprint(record):
        line["sequence_sha256"] = fingerprint(record)
    return json.dumps(line, separators=(",", ":"))


def stamp(results, labels_path):
    by_key = {json.dumps(r["key"], sort_keys=True): r for r in read_jsonl(results)}
    labels = read_jsonl(labels_path)
    stamped = 0
    for label in labels:
        record = by_key.get(json.dumps(label["key"], sort_keys=True))
        if record is not None and "sequence_sha256" not in label and fingerprint(record):
            label["sequence_sha256"] = fingerprint(record)
            stamped += 1
    with open(labels_path, "w", encoding="utf-8") as f:
        for label in labels:
            f.write(json.dumps(label, ensure_ascii=False) + "\n")
    print(f"{labels_path}: {stamped} of {len(labels)} labels stamped", file=sys.stderr)


def system_lines(record):
    out = [key_line(record)]
    if record.get("error"):
        out.append(f'  ERROR: {record["error"]}')
        return out
    if record.get("baseline"):
        steps = record["baseline"]["steps"]
    else:
        transfer = record["transfer"]
        activity = transfer.get("core_activity")
        if activity:
            out.append(f'  core activity: {activity["verb"]} {activity["noun"]}')
        steps = transfer["target_sequence"]["steps"]
    for i, step in enumerate(steps):
        if step["decision"] == "drop":
            out.append(f'  -- (dropped S[{step["source"]}])')
            continue
        makes = f' makes {step["makes"]}' if step.get("makes") else ""
        out.append(f'  {i:>2}. [{step["decision"]} S[{step["source"]}]] {step["text"]}'
                   f'   {{{", ".join(step["objects"])}}}{makes}')
    if record.get("transfer") and record["transfer"].get("execution"):
        out.append(f'  executor: {executor_line(record["transfer"]["execution"])}')
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path)
    parser.add_argument("--data", type=Path, default=Path(__file__).resolve().parent.parent / "data")
    parser.add_argument("--pair", action="append", default=[])
    parser.add_argument("--retask", default=os.environ.get("RETASK_BIN", "retask"),
                        help="the retask binary that prints a pair's task (default: $RETASK_BIN, else retask)")
    parser.add_argument("--stamp", type=Path, metavar="LABELS",
                        help="add the fingerprints of this run's records to LABELS.jsonl and exit")
    args = parser.parse_args()
    if args.stamp:
        stamp(args.results, args.stamp)
        return

    records = read_jsonl(args.results)
    goals = {r["video_id"]: r["goal_description"] for r in read_jsonl(args.data / "records.jsonl")}
    pairs = {p["pair_id"]: p for p in read_jsonl(args.data / "pairs.jsonl")}
    by_pair = OrderedDict()
    for record in records:
        pair_id = record["key"]["pair_id"]
        if args.pair and pair_id not in args.pair:
            continue
        by_pair.setdefault(pair_id, []).append(record)
    if not by_pair:
        sys.exit(f"label-view: no records in {args.results} (for the pairs asked)")

    for pair_id, group in by_pair.items():
        pair = pairs.get(pair_id)
        if pair is None:
            sys.exit(f"label-view: pair {pair_id} of {args.results} is not in {args.data}/pairs.jsonl")
        task = json.loads(subprocess.run(
            [args.retask, "transfer", "--data", str(args.data), "--pair", pair_id, "--print-task"],
            check=True, capture_output=True, text=True).stdout)
        print("=" * 100)
        print(f'{pair_id}   inclusion {pair["inclusion_ratio"]:.2f}')
        print(f'goal: {goals.get(pair["source_video"], "?")}')
        print("S:")
        for i, step in enumerate(task["source_sequence"]):
            print(f"  S[{i}] {step}")
        print("G_t:")
        print("\n".join(scene_lines(task["target_scene"])))
        for record in group:
            print("-" * 100)
            print("\n".join(system_lines(record)))


if __name__ == "__main__":
    main()
