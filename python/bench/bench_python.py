"""The Python package against the dha binary, on this machine in one run:

1. ``dha.train(job)`` against ``dha train JOB.json`` (the wall time of the command, process start
   included), alternated, on jobs at the paper's sizes with short budgets;
2. ``Model.predict`` of 10,000 initial states for 100 steps against ``docs/dha_model.py`` (the
   numpy reader of the model format) on the same model file, on one thread and by default (one
   per core this process may use); the reader with numpy's BLAS at its default thread count (in
   this process) and at one thread (in a child process started with ``OPENBLAS_NUM_THREADS=1``,
   as numpy reads it only at import).

    python python/bench/bench_python.py --dha target/release/dha [--rounds 5] [--json]

Build both in release first (``cargo build --release``, ``pip install ./python``). Prints a
table and the CPU; ``--json`` prints the numbers as one JSON object.
"""
import argparse
import importlib.util
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import dha

ROOT = Path(__file__).resolve().parents[2]

JOBS = {
    "C10 DAE, |X| 50, |Z| 150, 4 epochs": {
        "system": {"kind": "linear", "group": "C10", "state_dim": 50},
        "model": {"kind": "dae"},
        "training": {"epochs": 4},
    },
    "C10 eDAE, |X| 50, |Z| 150, 4 epochs": {
        "system": {"kind": "linear", "group": "C10", "state_dim": 50},
        "model": {"kind": "edae"},
        "training": {"epochs": 4},
    },
    "mini-cheetah eDAE K4xC2, 2 epochs": {
        "system": {"kind": "mini_cheetah", "group": "K4xC2"},
        "model": {"kind": "edae"},
        "training": {"epochs": 2},
    },
}


def cpu() -> str:
    info = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    field = lambda k: next((l.split(":", 1)[1].strip() for l in info.splitlines() if l.split(":")[0].strip() == k), "?")
    flags = field("flags").split()
    isa = " ".join(f for f in ["avx2", "avx512f", "avx512_bf16", "amx_bf16"] if f in flags)
    return f"{field('model name')} (family {field('cpu family')}, model {field('model')}; {isa}), {os.cpu_count()} CPUs"


def time_cli(dha_bin: str, job: dict, tmp: Path) -> float:
    path = tmp / "job.json"
    path.write_text(json.dumps(job))
    start = time.perf_counter()
    subprocess.run([dha_bin, "train", str(path), "--out", str(tmp / "r.json")], check=True,
                   capture_output=True, env=dict(os.environ, DHA_DATA_DIR=str(ROOT / "data")))
    return time.perf_counter() - start


def time_python(job: dict) -> float:
    start = time.perf_counter()
    dha.train(job, progress=False, data_dir=ROOT / "data")
    return time.perf_counter() - start


def reference_reader():
    spec = importlib.util.spec_from_file_location("dha_model", ROOT / "docs" / "dha_model.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


NUMPY_CHILD = """
import importlib.util, json, statistics, sys, time
import numpy as np
spec = importlib.util.spec_from_file_location("dha_model", sys.argv[1])
ref = importlib.util.module_from_spec(spec); spec.loader.exec_module(ref)
header, tensors = ref.load(sys.argv[2])
x0 = np.load(sys.argv[3])
ref.forecast(header, tensors, x0, 100)
runs = []
for _ in range(int(sys.argv[4])):
    start = time.perf_counter(); ref.forecast(header, tensors, x0, 100); runs.append(time.perf_counter() - start)
print(json.dumps(statistics.median(runs)))
"""


def blas_threads() -> str:
    """numpy's BLAS threads by default, as threadpoolctl reports them (when installed)."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return "?"
    return ",".join(str(i["num_threads"]) for i in threadpool_info() if i.get("user_api") == "blas") or "?"


def time_numpy_one_thread(model_file: Path, x0_file: Path, rounds: int) -> float:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", NUMPY_CHILD, str(ROOT / "docs" / "dha_model.py"), str(model_file),
                          str(x0_file), str(rounds)], check=True, capture_output=True, text=True, env=env)
    return float(out.stdout)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dha", default=str(ROOT / "target" / "release" / "dha"), help="the dha binary")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--json", action="store_true")
    p.add_argument("--only", choices=["train", "predict"], help="run one of the two benchmarks")
    args = p.parse_args()
    out = {"cpu": cpu(), "python": platform.python_version(), "dha": dha.__version__, "train": [], "predict": {}}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for name, job in JOBS.items() if args.only != "predict" else []:
            time_python(job)  # warm: page cache, the dataset's files
            cli, py = [], []
            for _ in range(args.rounds):
                cli.append(time_cli(args.dha, job, tmp))
                py.append(time_python(job))
            ratio = statistics.median(p_ / c for p_, c in zip(py, cli))
            out["train"].append({"job": name, "cli_seconds": statistics.median(cli),
                                 "python_seconds": statistics.median(py), "python_over_cli": ratio})
        if args.only == "train":
            print(json.dumps(out, indent=2))
            return
        # Predict: a C10 eDAE model file; 10,000 states x 100 steps.
        model = dha.train({**JOBS["C10 eDAE, |X| 50, |Z| 150, 4 epochs"], "training": {"epochs": 2}}, progress=False).model
        model.save(tmp / "m.safetensors")
        x0 = np.random.default_rng(0).normal(size=(10_000, model.state_dim))
        ref = reference_reader()
        header, tensors = ref.load(str(tmp / "m.safetensors"))
        times = {}
        for what, f in [
            ("dha_model.py (numpy)", lambda: ref.forecast(header, tensors, x0, 100)),
            ("Model.predict, 1 thread", lambda: model.predict(x0, 100, threads=1)),
            (f"Model.predict, default ({len(os.sched_getaffinity(0))} threads)", lambda: model.predict(x0, 100)),
        ]:
            f()
            runs = []
            for _ in range(args.rounds):
                start = time.perf_counter()
                f()
                runs.append(time.perf_counter() - start)
            times[what] = statistics.median(runs)
        np.save(tmp / "x0.npy", x0)
        times["dha_model.py (numpy), 1 BLAS thread"] = time_numpy_one_thread(tmp / "m.safetensors", tmp / "x0.npy",
                                                                            args.rounds)
        base, base1 = times["dha_model.py (numpy)"], times["dha_model.py (numpy), 1 BLAS thread"]
        out["numpy_blas_threads_default"] = blas_threads()
        out["predict"] = {k: {"seconds": v, "speedup": base / v, "speedup_vs_one_thread_numpy": base1 / v}
                          for k, v in times.items()}
        np.testing.assert_allclose(model.predict(x0[:100], 100), ref.forecast(header, tensors, x0[:100], 100),
                                   rtol=1e-4, atol=1e-5)
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"CPU: {out['cpu']}; Python {out['python']}, dha {out['dha']}; medians of {args.rounds} alternated rounds")
    print(f"\n{'job':40} {'dha train':>10} {'dha.train':>10} {'ratio':>7}")
    for r in out["train"]:
        print(f"{r['job']:40} {r['cli_seconds']:9.2f}s {r['python_seconds']:9.2f}s {r['python_over_cli']:7.3f}")
    print(f"\n{'10,000 states x 100 steps':40} {'seconds':>10} {'vs numpy':>9} {'vs numpy, 1 thread':>19}")
    for k, v in out["predict"].items():
        print(f"{k:40} {v['seconds']:10.3f} {v['speedup']:8.1f}x {v['speedup_vs_one_thread_numpy']:18.1f}x")
    print(f"(numpy's BLAS by default: {out['numpy_blas_threads_default']} threads)")


if __name__ == "__main__":
    main()
