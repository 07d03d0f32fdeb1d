"""Benchmark of the LiDAR ConvNet on this machine's CPU: training and inference samples/s, peak memory,
one 5k-sample training at the quick profile's settings, and deep-ensemble training strategies.

    .venv/bin/python benchmarks/bench_detector.py [--sizes 32 48 100] [--threads 2] [--short]

Prints a table and writes benchmarks/results/detector.json. Ratios are measured in the same run against
a baseline (the ensemble: E sequential trainings with all threads). The data are random sparse maps (10 %
of pixels set, like a frustum): convolution cost does not depend on the values.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from detector.ensemble import train_ensemble  # noqa: E402
from detector.infer import predict  # noqa: E402
from detector.model import NetConfig, count_parameters  # noqa: E402
from detector.train import NetTrainConfig, TensorData, train_network  # noqa: E402


def fake_data(n: int, size: int, classes: int = 5, seed: int = 0) -> TensorData:
    g = torch.Generator().manual_seed(seed)
    maps = torch.rand(n, 2, size, size, generator=g)
    maps *= (torch.rand(n, 1, size, size, generator=g) < 0.1).float()
    labels = torch.randint(0, classes, (n,), generator=g)
    targets = torch.rand(n, 4, generator=g) * 0.6
    return TensorData(maps, labels, targets, None)


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def train_rate(cfg: NetConfig, n: int, threads: int, channels_last: bool = False) -> float:
    """Training samples/s: one epoch over n samples (batch 64), after one warm-up batch."""
    data = fake_data(n, cfg.size)
    warm = TensorData(data.maps[:64], data.labels[:64], data.targets[:64])
    tc = NetTrainConfig(epochs=1, batch_size=64, patience=0, num_threads=threads, channels_last=channels_last)
    train_network(warm, None, cfg, tc, seed=0)
    t = time.perf_counter()
    train_network(data, None, cfg, tc, seed=0)
    return n / (time.perf_counter() - t)


def infer_rate(cfg: NetConfig, n: int, threads: int, mc: int = 0) -> float:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    from detector.model import FrustumNet

    model = FrustumNet(cfg).eval()
    data = fake_data(n, cfg.size).maps
    predict(model, data[:64], mc_samples=mc)
    t = time.perf_counter()
    predict(model, data, mc_samples=mc)
    return n / (time.perf_counter() - t)


def load_quick() -> tuple[dict, dict, int]:
    """net/train sections and S of the quick profile."""
    from core.config import load_profile

    y = load_profile("quick")
    size = int(((y.get("extract") or {}).get("frustum") or {}).get("size", 32))
    return dict(y.get("net") or {}), dict(y.get("train") or {}), size


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[32, 48, 100])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--short", action="store_true", help="fewer samples (a smoke run, noisier)")
    ap.add_argument("--skip-5k", action="store_true", help="skip the 5k-sample training")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "detector.json")
    args = ap.parse_args(argv)
    n_train = 256 if args.short else 1024
    n_inf = 512 if args.short else 2048
    res: dict = {
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "torch": torch.__version__,
            "load_avg_at_start": os.getloadavg(),
        },
        "threads": args.threads,
        "rates": [],
    }
    rows = []
    for size in args.sizes:
        for pool_after in (4, 2, 1):
            cfg = NetConfig(size=size, pool_after=pool_after)
            n = max(128, n_train * (32 * 32) // (size * size))
            tr = train_rate(cfg, n, args.threads)
            tr_cl = train_rate(cfg, n, args.threads, channels_last=True)
            inf = infer_rate(cfg, n_inf if size <= 48 else n_inf // 4, args.threads)
            inf_mc = infer_rate(cfg, n_inf if size <= 48 else n_inf // 4, args.threads, mc=20)
            row = {
                "size": size,
                "pool_after": pool_after,
                "params": count_parameters_cfg(cfg),
                "train_samples_per_s": tr,
                "train_channels_last_samples_per_s": tr_cl,
                "infer_samples_per_s": inf,
                "infer_mc20_samples_per_s": inf_mc,
            }
            res["rates"].append(row)
            rows.append(row)
            print(
                f"S={size:3d} pool_after={pool_after}: train {tr:7.0f}/s (channels-last {tr_cl:7.0f}/s), "
                f"infer {inf:7.0f}/s, MC-dropout T=20 {inf_mc:7.0f}/s",
                flush=True,
            )

    # One network on 5k samples at the quick profile's S and settings (epochs as the profile says).
    qnet, qtrain, qsize = load_quick()
    if not args.skip_5k:
        n5 = 1000 if args.short else 5000
        cfg = NetConfig(size=qsize, **{k: v for k, v in qnet.items() if k in NetConfig.__dataclass_fields__})
        tc_kw = {k: v for k, v in qtrain.items() if k in NetTrainConfig.__dataclass_fields__}
        tc_kw.update(num_threads=args.threads, patience=0)  # all epochs: the worst case
        tc = NetTrainConfig(**tc_kw)
        data = fake_data(n5, qsize)
        t = time.perf_counter()
        train_network(data, None, cfg, tc, seed=0)
        dt = time.perf_counter() - t
        res["train_5k"] = {
            "samples": n5,
            "size": qsize,
            "net": qnet,
            "epochs": tc.epochs,
            "batch_size": tc.batch_size,
            "seconds": dt,
            "target_seconds": 120,
        }
        print(
            f"\none network, {n5} samples, S={qsize}, {tc.epochs} epochs, net {qnet}: {dt:.1f} s "
            f"(target < 120 s for 5000)",
            flush=True,
        )

    # Ensemble strategies: E members, same data and seeds.
    members = 3 if args.short else 5
    ne = 256 if args.short else 1000
    cfg = NetConfig(size=qsize, **{k: v for k, v in qnet.items() if k in NetConfig.__dataclass_fields__})
    data = fake_data(ne, qsize)
    strategies = {}
    for name, kw, tc in (
        (
            "sequential, 2 threads (baseline)",
            {"strategy": "sequential"},
            NetTrainConfig(epochs=2, patience=0, num_threads=args.threads),
        ),
        (
            "sequential, 2 threads, channels-last",
            {"strategy": "sequential"},
            NetTrainConfig(epochs=2, patience=0, num_threads=args.threads, channels_last=True),
        ),
        (
            "sequential, 1 thread",
            {"strategy": "sequential"},
            NetTrainConfig(epochs=2, patience=0, num_threads=1),
        ),
        (
            "2 worker processes x 1 thread",
            {"strategy": "processes", "workers": 2},
            NetTrainConfig(epochs=2, patience=0, num_threads=1),
        ),
    ):
        t = time.perf_counter()
        train_ensemble(data, None, cfg, tc, members=members, **kw)
        strategies[name] = time.perf_counter() - t
    base = strategies["sequential, 2 threads (baseline)"]
    speedup = {k: base / v for k, v in strategies.items()}
    res["ensemble"] = {
        "members": members,
        "samples": ne,
        "epochs": 2,
        "size": qsize,
        "seconds": strategies,
        "speedup_vs_sequential": speedup,
    }
    print(f"\nensemble of {members} (S={qsize}, {ne} samples, 2 epochs)")
    print(f"{'strategy':<40}{'seconds':>9}{'speed-up':>10}")
    for k, v in strategies.items():
        print(f"{k:<40}{v:>9.1f}{base / v:>10.2f}")
    res["peak_rss_mb"] = peak_rss_mb()
    res["load_avg_at_end"] = os.getloadavg()
    print(
        f"\npeak RSS {res['peak_rss_mb']:.0f} MB; load average start {res['machine']['load_avg_at_start']}, "
        f"end {res['load_avg_at_end']}"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


def count_parameters_cfg(cfg: NetConfig) -> int:
    from detector.model import FrustumNet

    return count_parameters(FrustumNet(cfg))


if __name__ == "__main__":
    sys.exit(main())
