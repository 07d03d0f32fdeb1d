"""Benchmark of deep-ensemble training (E members that differ only in their seed) against E sequential
trainings with all threads and glibc's default allocator, each strategy in a fresh process of the same run
(the allocator is process-wide), on a workload the size of a real active-learning step.

    .venv/bin/python benchmarks/bench_ensemble.py [--net paper-s32|quick] [--samples N] [--epochs K] [--short]

Strategies: sequential with all threads (the baseline), the same with `core.allocator.keep_freed_memory`,
the same with channels-last convolutions, `train_ensemble(strategy="processes")` (W single-thread workers,
each training whole members; its workers keep freed memory as `core.workers.process_pool` starts them),
and processes with channels-last. Prints a table and writes benchmarks/results/ensemble.json (wall seconds,
CPU seconds, speed-up = baseline wall / wall). Each member's final weights are hashed, so the JSON also says
which strategies train the same networks.

The default net is the paper's layout at S=32 (32 kernels, pooling after conv 4, batch 64), the network
the issue's reference figures were measured on; `--net quick` is the quick profile's (16 kernels, pooling
after conv 1, batch 32).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

NETS = {
    "paper-s32": ({"size": 32, "channels": 32, "pool_after": 4}, 64),
    "quick": ({"size": 32, "channels": 16, "pool_after": 1, "pool_out": 8}, 32),
}

_CHILD = """
import hashlib, json, resource, sys, time
sys.path.insert(0, {root!r}); sys.path.insert(0, {bench!r})
from core.allocator import keep_freed_memory
tuned = keep_freed_memory()
import torch
from bench_detector import fake_data
from detector.model import NetConfig
from detector.ensemble import train_ensemble
from detector.train import NetTrainConfig
cfg = NetConfig(**{net!r})
tc = NetTrainConfig(epochs={epochs}, batch_size={batch}, patience=0, num_threads={threads},
                 channels_last={channels_last})
data = fake_data({samples}, cfg.size)
r0 = resource.getrusage(resource.RUSAGE_SELF); c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
t = time.perf_counter()
fitted = train_ensemble(data, None, cfg, tc, members={members}, strategy={strategy!r}, workers={workers})
wall = time.perf_counter() - t
r1 = resource.getrusage(resource.RUSAGE_SELF); c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
cpu = sum(b.ru_utime + b.ru_stime - a.ru_utime - a.ru_stime for a, b in ((r0, r1), (c0, c1)))
sha = []
for m in fitted.models:
    h = hashlib.sha256()
    for k, v in sorted(m.state_dict().items()):
        h.update(k.encode()); h.update(v.detach().contiguous().numpy().tobytes())
    sha.append(h.hexdigest()[:16])
print(json.dumps({{"tuned": tuned, "wall_s": wall, "cpu_s": cpu, "members_sha": sha,
                  "system_s": (r1.ru_stime - r0.ru_stime) + (c1.ru_stime - c0.ru_stime)}}))
"""


def measure(case: dict, net: dict, batch: int, samples: int, epochs: int, members: int, threads: int) -> dict:
    code = _CHILD.format(
        root=str(ROOT),
        bench=str(ROOT / "benchmarks"),
        net=net,
        epochs=epochs,
        batch=batch,
        threads=case["threads"] if case["strategy"] == "sequential" else 1,
        channels_last=case["channels_last"],
        samples=samples,
        members=members,
        strategy=case["strategy"],
        workers=threads if case["strategy"] == "processes" else 0,
    )
    env = {**os.environ, "FRUSTAL_MALLOC": case["malloc"]}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"case {case['name']!r} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--net", choices=sorted(NETS), default="paper-s32")
    ap.add_argument("--samples", type=int, default=1000, help="labelled samples a member trains on")
    ap.add_argument("--epochs", type=int, default=5)
    ap.add_argument("--members", type=int, default=5, help="E (the paper's 5)")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="cores to use (default all)")
    ap.add_argument("--short", action="store_true", help="a tiny workload (a smoke run: spawning dominates)")
    ap.add_argument("--out", type=Path, default=None, help="default benchmarks/results/ensemble[_NET].json")
    args = ap.parse_args(argv)
    if args.short:
        args.samples, args.epochs, args.members = 128, 1, 2
    net, batch = NETS[args.net]
    out = args.out or ROOT / "benchmarks" / "results" / (
        "ensemble.json" if args.net == "paper-s32" else f"ensemble_{args.net}.json"
    )
    n = args.threads
    cases = [
        {"name": f"sequential, {n} threads (baseline)", "strategy": "sequential", "threads": n,
         "channels_last": False, "malloc": "default"},
        {"name": f"sequential, {n} threads, allocator kept", "strategy": "sequential", "threads": n,
         "channels_last": False, "malloc": ""},
        {"name": f"sequential, {n} threads, allocator, channels-last", "strategy": "sequential", "threads": n,
         "channels_last": True, "malloc": ""},
        {"name": f"{n} processes x 1 thread, allocator", "strategy": "processes", "threads": n,
         "channels_last": False, "malloc": ""},
        {"name": f"{n} processes x 1 thread, allocator, channels-last", "strategy": "processes", "threads": n,
         "channels_last": True, "malloc": ""},
    ]  # fmt: skip
    res: dict = {
        "net": args.net,
        "net_config": net,
        "batch_size": batch,
        "samples": args.samples,
        "epochs": args.epochs,
        "members": args.members,
        "threads": n,
        "cpu_count": os.cpu_count(),
        "load_avg_at_start": os.getloadavg(),
        "cases": [],
    }
    print(
        f"ensemble of {args.members}, net {args.net} {net}, batch {batch}, {args.samples} samples x "
        f"{args.epochs} epochs a member"
    )
    print(f"{'strategy':<52}{'wall s':>8}{'CPU s':>8}{'sys s':>7}{'speed-up':>10}")
    base = None
    for case in cases:
        m = measure(case, net, batch, args.samples, args.epochs, args.members, n)
        base = base or m["wall_s"]
        row = {**case, **m, "speedup_vs_baseline": base / m["wall_s"]}
        res["cases"].append(row)
        print(
            f"{case['name']:<52}{m['wall_s']:>8.1f}{m['cpu_s']:>8.1f}{m['system_s']:>7.1f}"
            f"{base / m['wall_s']:>10.2f}",
            flush=True,
        )
    best = max(res["cases"], key=lambda r: r["speedup_vs_baseline"])
    res["fastest"] = {"name": best["name"], "speedup_vs_baseline": best["speedup_vs_baseline"]}
    groups: dict[tuple, list[str]] = {}
    for r in res["cases"]:
        groups.setdefault(tuple(r["members_sha"]), []).append(r["name"])
    res["same_networks"] = [g for g in groups.values() if len(g) > 1]
    res["load_avg_at_end"] = os.getloadavg()
    print(f"fastest: {best['name']} ({best['speedup_vs_baseline']:.2f}x); target >= 1.3x")
    for g in res["same_networks"]:
        print("identical networks: " + "; ".join(g))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
