"""PyTorch reference of `dha bench train`'s DAE step, for comparison on the same machine.

The same sizes as dha's cases: synthetic (state 50, latent 150, hidden 256, 5 layers, ELU,
H = 2, batch 1024) and mini_cheetah (state 46, latent 230, hidden 256, 5 layers, ReLU, H = 30,
batch 512); the same loss (reconstruction, state prediction over H steps, latent prediction
summed over the H steps and divided by the (H + 1) B states, as dha's)
and Adam. Precisions: f32, and bf16 autocast (the products in bf16, the rest f32: PyTorch's own
mixed precision). Also this machine's matrix-product rates with PyTorch (oneDNN), f32 and bf16.
The JAX reference of the same step is `jax_step.py` beside this file; `check_same_loss.py`
checks that the two compute the same loss and the same Adam step.

Install (one venv for torch_step.py, jax_step.py and check_same_loss.py; versions pinned in
requirements.txt beside this file; torch from PyPI also pulls its CUDA packages, about 6 GB):
    python3 -m venv .venv
    .venv/bin/pip install -r koopman/bench/requirements.txt
Run (one thread, as `dha bench train --threads 1`; taskset keeps it on one core):
    taskset -c 1 .venv/bin/python koopman/bench/torch_step.py --threads 1 --json
    taskset -c 1 .venv/bin/python koopman/bench/torch_step.py --threads 1 \
        --case mini_cheetah --precision bf16 --seconds 3 --json
"""

import argparse
import json
import time

import torch

CASES = {
    "synthetic": dict(dx=50, dz=150, act=torch.nn.ELU, H=2, B=1024),
    "mini_cheetah": dict(dx=46, dz=230, act=torch.nn.ReLU, H=30, B=512),
}
HIDDEN, LAYERS = 256, 5
LR = 1e-4


def mlp(i, o, act):
    mods, d = [], i
    for _ in range(LAYERS - 1):
        mods += [torch.nn.Linear(d, HIDDEN), act()]
        d = HIDDEN
    mods += [torch.nn.Linear(d, o)]
    return torch.nn.Sequential(*mods)


def build(case):
    """Encoder, decoder and Koopman map with PyTorch's default (uniform) initialisation."""
    dx, dz, act = case["dx"], case["dz"], case["act"]
    enc, dec = mlp(dx, dz, act), mlp(dz, dx, act)
    K = torch.nn.Linear(dz, dz, bias=False)
    return enc, dec, K


def dae_loss(enc, dec, K, x, precision):
    """The DAE loss of windows x (H + 1, B, dx): reconstruction + state prediction + latent prediction."""
    H, B, dx = x.shape
    H -= 1
    dz = K.weight.shape[0]
    gamma = (dz / dx) ** 0.5
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
        z = enc(x.reshape(-1, dx)).reshape(H + 1, B, dz)
        xr = dec(z.reshape(-1, dz)).reshape(H + 1, B, dx)
        zh = [z[0]]
        for _ in range(H):
            zh.append(K(zh[-1]))
        zp = torch.stack(zh[1:])
        xp = dec(zp.reshape(-1, dz)).reshape(H, B, dx)
    if precision == "bf16":
        z, xr, zp, xp = z.float(), xr.float(), zp.float(), xp.float()
    return (
        (x - xr).norm(dim=-1).mean()
        + torch.cat([xr[:1], xp]).sub(x).norm(dim=-1).mean()
        # dha's latent term: the H steps' errors over the (H + 1) B window states.
        + gamma * (z[1:] - zp).norm(dim=-1).sum() / (B * (H + 1))
    )


def step_fn(case, precision):
    dx, H, B = case["dx"], case["H"], case["B"]
    torch.manual_seed(0)
    enc, dec, K = build(case)
    params = list(enc.parameters()) + list(dec.parameters()) + list(K.parameters())
    opt = torch.optim.Adam(params, lr=LR)
    x = torch.randn(H + 1, B, dx)

    def step():
        opt.zero_grad(set_to_none=True)
        loss = dae_loss(enc, dec, K, x, precision)
        loss.backward()
        opt.step()

    return step


def timed(f, seconds, warmup=3):
    for _ in range(warmup):
        f()
    times, t0 = [], time.perf_counter()
    while len(times) < 5 or time.perf_counter() - t0 < seconds:
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    times.sort()
    return times[len(times) // 2], len(times)


def matmul_rate(dtype, m, k, n, seconds):
    a, b = torch.randn(m, k).to(dtype), torch.randn(k, n).to(dtype)
    best, t0 = float("inf"), time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        t = time.perf_counter()
        torch.mm(a, b)
        best = min(best, time.perf_counter() - t)
    return 2 * m * k * n / best / 1e9


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--case", choices=["synthetic", "mini_cheetah", "all"], default="all")
    ap.add_argument("--precision", choices=["f32", "bf16", "both"], default="both")
    ap.add_argument("--json", action="store_true", help="one JSON object per line")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    precisions = ["f32", "bf16"] if args.precision == "both" else [args.precision]
    out = []
    for dtype, name in [(torch.float32, "f32"), (torch.bfloat16, "bf16")]:
        rate = matmul_rate(dtype, 512, 512, 2048, 1.0)
        out.append(dict(kind="matmul", precision=name, shape="512x512x2048", gflops=rate))
    for cname, case in CASES.items():
        if args.case not in ("all", cname):
            continue
        for precision in precisions:
            s, reps = timed(step_fn(case, precision), args.seconds)
            out.append(
                dict(kind="step", case=cname, model="dae", precision=precision, threads=args.threads,
                     windows_per_s=case["B"] / s, step_ms=s * 1e3, steps_timed=reps)
            )
    for row in out:
        row["framework"] = "torch"
        row["torch"] = torch.__version__
        if args.json:
            print(json.dumps(row))
        elif row["kind"] == "matmul":
            print(f"torch {row['torch']} {row['precision']} matmul {row['shape']}: {row['gflops']:.1f} GFLOP/s")
        else:
            print(f"torch {row['torch']} {row['case']:<12} dae {row['precision']:<4} threads {row['threads']}  "
                  f"{row['windows_per_s']:>9.0f} windows/s  step {row['step_ms']:.2f} ms")


if __name__ == "__main__":
    main()
