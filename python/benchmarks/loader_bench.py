#!/usr/bin/env python3
"""Samples/s of the Python loader (pmp.Loader, batches copied into NumPy) against the C++
loader (`pmp bench loader`) and CALVIN's per-frame .npz loading, measured in the same run on the
same dataset and configuration.

    PYTHONPATH=build/python /usr/bin/python3 python/benchmarks/loader_bench.py \
        --pmp build/tools/pmp [--workers 2] [--batch 128] [--steps 12] [--dir DIR]

First `pmp bench loader --stored --json` generates its CALVIN-shaped synthetic dataset (RGB
PNG 200x200 and 84x84, stored point maps, state, action chunk 10) in DIR/calvin-like-png and
times the C++
reader; then the same loader configuration (case_config in benchmarks/datasets/
loader_bench.cpp: chunk-buffer shuffle, prefetch max(2, 2 x workers), the same cache) is timed
through pmp.Loader, with the same warm-up and number of timed batches (copies, and views with
copy=False), and once more with each batch of copies turned into torch tensors
(pmp.torch.to_torch, no further copy) when torch is installed. The cases run in interleaved
rounds (--repeat) and the median round of each is reported.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import pmp

OBSERVATIONS = ["rgb/static", "pointmap/static", "rgb/gripper", "pointmap/gripper", "state"]


def cpp_bench(args, directory, calvin=False):
    """One `pmp bench loader` run; with `calvin`, also CALVIN's per-frame .npz loading
    (benchmarks/datasets/calvin_npz_baseline.py, the way CALVIN's own loader reads frames)."""
    cmd = [args.pmp, "bench", "loader", "--stored", "--json", *([] if calvin else ["--no-calvin"]),
           "--workers", str(args.workers), "--batch", str(args.batch), "--steps", str(args.steps),
           "--episodes", str(args.episodes), "--episode-steps", str(args.episode_steps),
           "--cache-mib", str(args.cache_mib), "--dir", directory]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    report = json.loads(out)
    case = next(c for c in report["cases"] if c["pointmaps"] == "stored")
    return report, case


def nbytes_of(value):
    """Bytes of a NumPy array or torch tensor; 0 for the lists of str."""
    if hasattr(value, "element_size"):
        return value.element_size() * value.nelement()
    return getattr(value, "nbytes", 0)


def median_case(runs):
    """The run with the median samples/s."""
    return sorted(runs, key=lambda r: r["samples_per_s"])[len(runs) // 2]


def python_bench(args, directory, convert=None, copy=True):
    config = {"observations": OBSERVATIONS, "action": "actions", "action_chunk": 10,
              "batch_size": args.batch, "workers": args.workers,
              "prefetch_batches": max(2, 2 * args.workers),
              "cache_bytes": int(args.cache_mib * (1 << 20)), "shuffle": "chunk_buffer",
              "epochs": 0, "pointmaps": "stored"}
    with pmp.Loader(directory, config, copy=copy) as loader:
        it = iter(loader)
        for _ in range(config["prefetch_batches"] + args.workers + 2):  # as the C++ warm-up
            next(it)
        samples, nbytes = 0, 0
        cpu0, t0 = time.process_time(), time.perf_counter()
        for _ in range(args.steps):
            b = next(it)
            if convert:
                b = convert(b)
            samples += len(b["episode"])
            nbytes += sum(nbytes_of(v) for v in b.values())
        seconds = time.perf_counter() - t0
        cpu = time.process_time() - cpu0
    return {"samples_per_s": samples / seconds, "mb_per_s": nbytes / seconds / 1e6,
            "cpu_ms_per_sample": 1e3 * cpu / samples}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pmp", default=os.environ.get("PMP_BINARY", "build/tools/pmp"),
                   help="the pmp CLI (default: $PMP_BINARY or build/tools/pmp)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--steps", type=int, default=12, help="timed batches (default 12)")
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--episode-steps", type=int, default=48)
    p.add_argument("--cache-mib", type=float, default=128)
    p.add_argument("--dir", help="keep the dataset here (reused by later runs)")
    p.add_argument("--repeat", type=int, default=3,
                   help="rounds of all cases, interleaved; the median is reported (default 3)")
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")
    args = p.parse_args()

    try:
        import pmp.torch
        to_torch = pmp.torch.to_torch
    except ImportError:
        to_torch = None
    cpp_runs, py_runs, view_runs, torch_runs = [], [], [], []
    with tempfile.TemporaryDirectory(prefix="pmp-py-loader-bench-") as tmp:
        directory = args.dir or os.path.join(tmp, "ds")
        # pmp bench loader keeps its dataset in a subdirectory named after the RGB codec; the
        # first round writes it, the later ones reuse it. Rounds interleave the cases, so load
        # from other processes on the machine spreads over all of them.
        data = os.path.join(directory, "calvin-like-png")
        calvin = None
        for round_index in range(args.repeat):
            report, case = cpp_bench(args, directory, calvin=round_index == 0)
            if round_index == 0:
                calvin = report.get("calvin_npz")
            cpp_runs.append(case)
            py_runs.append(python_bench(args, data))
            view_runs.append(python_bench(args, data, copy=False))
            if to_torch:
                torch_runs.append(python_bench(args, data, to_torch))
    cpp, py, views = median_case(cpp_runs), median_case(py_runs), median_case(view_runs)
    torch_case = median_case(torch_runs) if torch_runs else None
    result = {"batch": args.batch, "workers": args.workers, "cores": os.cpu_count(),
              "repeat": args.repeat,
              "all_samples_per_s": {"cpp": [round(r["samples_per_s"]) for r in cpp_runs],
                                    "python": [round(r["samples_per_s"]) for r in py_runs],
                                    "python_views": [round(r["samples_per_s"])
                                                     for r in view_runs],
                                    "python_torch": [round(r["samples_per_s"])
                                                     for r in torch_runs]},
              "sample_mb": report["sample_mb"], "samples_per_epoch": report["samples_per_epoch"],
              "cpp": {k: cpp[k] for k in ("samples_per_s", "mb_per_s", "cpu_ms_per_sample")},
              "python": py, "python_views": views, "python_torch": torch_case,
              "calvin_npz": calvin,
              "python_vs_cpp": py["samples_per_s"] / cpp["samples_per_s"],
              "python_views_vs_cpp": views["samples_per_s"] / cpp["samples_per_s"]}
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"loader: batches of {args.batch} CALVIN-shaped samples ({report['sample_mb']:.2f} MB "
          f"each), {args.workers} workers, {os.cpu_count()} cores, {args.steps} timed batches, "
          f"median of {args.repeat} interleaved rounds")
    print(f"  {'case':<38} {'samples/s':>10} {'MB/s':>8} {'CPU ms/smp':>11}")
    rows = [("C++ loader (pmp bench loader)", result["cpp"]),
            ("Python pmp.Loader (NumPy copies)", py),
            ("Python pmp.Loader(copy=False) (views)", views)]
    if torch_case:
        rows.append(("Python pmp.Loader + torch.from_numpy", torch_case))
    for name, r in rows:
        print(f"  {name:<38} {r['samples_per_s']:>10.0f} {r['mb_per_s']:>8.0f} "
              f"{r['cpu_ms_per_sample']:>11.2f}")
    if calvin and calvin.get("frame_only_samples_per_s"):
        print(f"  {'CALVIN npz: observation frame':<38} "
              f"{calvin['frame_only_samples_per_s']:>10.0f}")
        print(f"  {'CALVIN npz: window of ' + str(calvin['window']) + ' frames':<38} "
              f"{calvin['window_samples_per_s']:>10.0f}")
        print(f"  Python views / CALVIN npz frame: "
              f"{views['samples_per_s'] / calvin['frame_only_samples_per_s']:.1f}x")
    elif calvin:
        print(f"  (CALVIN npz baseline not run: {calvin.get('note', '')})")
    print(f"  Python / C++: {result['python_vs_cpp']:.2f} (copies), "
          f"{result['python_views_vs_cpp']:.2f} (views); every round, samples/s: "
          f"{json.dumps(result['all_samples_per_s'])}")


if __name__ == "__main__":
    sys.exit(main())
