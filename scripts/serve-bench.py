#!/usr/bin/env python3
"""Aggregate decode speed of an OpenAI-compatible server (`retask serve`, llama-server) under
C concurrent clients: each client sends chat completions back to back (each its own seed, a
fixed max_tokens, no early stop wanted); aggregate tokens/s is the sum of the replies'
`usage.completion_tokens` over the wall time of the level. Python's standard library only.

    retask serve --port 8080 --threads 2 &
    scripts/serve-bench.py --url http://127.0.0.1:8080/v1 --clients 1,4,8

Prints one Markdown table row per level, with the CPU model and the load average at the start.
"""
import argparse
import json
import os
import threading
import time
import urllib.request


def cpu_model():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


def complete(url, model, max_tokens, seed):
    body = json.dumps({
        "model": model,
        "messages": [
            {"role": "system", "content": "You are a helpful kitchen assistant."},
            {"role": "user", "content": "Describe, step by step, how to cook a tomato soup."},
        ],
        "max_tokens": max_tokens,
        "temperature": 0.8,
        "seed": seed,
    }).encode()
    req = urllib.request.Request(url + "/chat/completions", data=body,
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=600) as r:
        reply = json.load(r)
    return reply["usage"]["completion_tokens"]


def level(url, model, clients, requests, max_tokens):
    tokens, failures, lock = [0], [0], threading.Lock()

    def client(c):
        for i in range(requests):
            try:
                n = complete(url, model, max_tokens, 1000 * c + i)
            except Exception as e:  # counted and reported, never hidden
                with lock:
                    failures[0] += 1
                print(f"client {c} request {i}: {e}")
                continue
            with lock:
                tokens[0] += n

    threads = [threading.Thread(target=client, args=(c,)) for c in range(clients)]
    start = time.monotonic()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return tokens[0], time.monotonic() - start, failures[0]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--url", default="http://127.0.0.1:8080/v1")
    ap.add_argument("--model", default="smollm2-135m-instruct")
    ap.add_argument("--clients", default="1,4,8")
    ap.add_argument("--requests", type=int, default=2, help="requests per client per level")
    ap.add_argument("--max-tokens", type=int, default=64)
    args = ap.parse_args()
    complete(args.url, args.model, 8, 0)  # warm-up: model pages in, first-request costs paid
    print(f"CPU: {cpu_model()} ({os.cpu_count()} logical CPUs); load average at start: "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("| clients | requests | decoded tokens | wall s | aggregate tok/s | failed |")
    print("|---:|---:|---:|---:|---:|---:|")
    for c in [int(x) for x in args.clients.split(",")]:
        n, secs, failed = level(args.url, args.model, c, args.requests, args.max_tokens)
        print(f"| {c} | {c * args.requests} | {n} | {secs:.1f} | {n / secs:.1f} | {failed} |",
              flush=True)
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
