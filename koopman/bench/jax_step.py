"""JAX reference of `dha bench train`'s DAE step, beside the PyTorch one (torch_step.py).

The same cases, sizes and loss as torch_step.py: synthetic (state 50, latent 150, hidden 256,
5 layers, ELU, H = 2, batch 1024) and mini_cheetah (state 46, latent 230, hidden 256, 5 layers,
ReLU, H = 30, batch 512); loss = reconstruction + state prediction over H steps + latent
prediction (weight sqrt(dz / dx); its H steps' errors divided by the (H + 1) B states, as
dha's), Adam (optax, lr 1e-4, PyTorch's defaults), one jitted step (`jax.jit`, parameters and
Adam state donated). Initialisation as PyTorch's `nn.Linear` default:
weights and biases uniform in +-1/sqrt(fan_in) (drawn with JAX's generator, so the values differ
from PyTorch's; check_same_loss.py loads the same numpy arrays into both to compare them).
Precisions: f32, and bf16 = every matrix product (forward and both backward products) on
bf16-rounded operands with f32 accumulation and f32 result
(`jnp.dot(a.astype(bf16), b.astype(bf16), preferred_element_type=f32)`), everything else
(bias, activations, norms, Adam) in f32. Also XLA's own f32 and bf16 matrix-product rates on
512x512x2048 (the bf16 one with bf16 operands and f32 result, as the step uses them).

Seen with jaxlib 0.10.2 on an AVX-512 BF16 CPU: XLA runs every dot of the step through its
YNNPACK fusions; a bf16 dot with f32 result runs at about twice the f32 rate in the plain form
a @ w, but at about the f32 rate when an operand is transposed (g @ w.T, a.T @ g: the backward
products), so the bf16 step is only 1.1x to 1.2x the f32 one (PyTorch's autocast: 1.7x to 2.2x).

Threads: before jax is imported, `--threads N` pins the process to the first N CPUs it may run
on (os.sched_setaffinity: XLA sizes its CPU thread pool from the CPUs it may run on) and, for
N = 1, sets XLA_FLAGS="--xla_cpu_multi_thread_eigen=false --xla_force_host_platform_device_count=1"
(one CPU device, no Eigen intra-op threads); XLA_FLAGS already set are kept and these appended.
Pin from outside as well with `taskset -c CPU` to choose the core.

Install (one venv for torch_step.py, jax_step.py and check_same_loss.py; versions pinned in
requirements.txt beside this file):
    python3 -m venv .venv
    .venv/bin/pip install -r koopman/bench/requirements.txt
Run (one thread, as `dha bench train --threads 1`):
    taskset -c 1 .venv/bin/python koopman/bench/jax_step.py --threads 1 --json
    taskset -c 1 .venv/bin/python koopman/bench/jax_step.py --threads 1 \
        --case mini_cheetah --precision bf16 --seconds 3 --json
"""

import argparse
import json
import os
import time

from xla_threads import pin_threads


def _cli():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--case", choices=["synthetic", "mini_cheetah", "all"], default="all")
    ap.add_argument("--precision", choices=["f32", "bf16", "both"], default="both")
    ap.add_argument("--json", action="store_true", help="one JSON object per line")
    return ap


if __name__ == "__main__":
    _ARGS = _cli().parse_args()
    pin_threads(_ARGS.threads)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import jaxlib  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

F32, BF16 = jnp.float32, jnp.bfloat16
CASES = {
    "synthetic": dict(dx=50, dz=150, act="elu", H=2, B=1024),
    "mini_cheetah": dict(dx=46, dz=230, act="relu", H=30, B=512),
}
HIDDEN, LAYERS = 256, 5
LR = 1e-4
# torch.nn.ELU (alpha 1): x for x > 0, expm1(x) otherwise; jax.nn.elu is the same function.
ACTS = {"elu": jax.nn.elu, "relu": jax.nn.relu}


@jax.custom_vjp
def mm_bf16(a, w):
    """a @ w on bf16-rounded operands, f32 accumulation and result; the backward products likewise."""
    return jnp.dot(a.astype(BF16), w.astype(BF16), preferred_element_type=F32)


def _mm_bf16_fwd(a, w):
    a16, w16 = a.astype(BF16), w.astype(BF16)
    return jnp.dot(a16, w16, preferred_element_type=F32), (a16, w16)


def _mm_bf16_bwd(res, g):
    a16, w16 = res
    g16 = g.astype(BF16)
    return (jnp.dot(g16, w16.T, preferred_element_type=F32),
            jnp.dot(a16.T, g16, preferred_element_type=F32))


mm_bf16.defvjp(_mm_bf16_fwd, _mm_bf16_bwd)


def mm(a, w, precision):
    if precision == "bf16":
        return mm_bf16(a, w)
    return jnp.dot(a, w, precision=jax.lax.Precision.HIGHEST)


def mlp_dims(i, o):
    return [i] + [HIDDEN] * (LAYERS - 1) + [o]


def init_params(key, case):
    """Parameters as PyTorch's nn.Linear default: W, b ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)).

    Layout: W is (in, out) (x @ W), the transpose of nn.Linear's weight; K likewise (z @ K)."""
    dx, dz = case["dx"], case["dz"]

    def linear(key, i, o, bias=True):
        kw, kb = jax.random.split(key)
        bound = 1.0 / np.sqrt(i)
        w = jax.random.uniform(kw, (i, o), F32, -bound, bound)
        return (w, jax.random.uniform(kb, (o,), F32, -bound, bound)) if bias else w

    def mlp(key, i, o):
        d = mlp_dims(i, o)
        keys = jax.random.split(key, LAYERS)
        return [linear(keys[j], d[j], d[j + 1]) for j in range(LAYERS)]

    ke, kd, kk = jax.random.split(key, 3)
    return dict(enc=mlp(ke, dx, dz), dec=mlp(kd, dz, dx), K=linear(kk, dz, dz, bias=False))


def params_from_torch_layout(enc, dec, K, dtype=np.float32):
    """Parameters from arrays in nn.Linear's layout: enc/dec = [(weight (out, in), bias)], K = weight."""
    t = lambda w: jnp.asarray(np.asarray(w, dtype).T)  # noqa: E731
    layer = lambda wb: (t(wb[0]), jnp.asarray(np.asarray(wb[1], dtype)))  # noqa: E731
    return dict(enc=[layer(wb) for wb in enc], dec=[layer(wb) for wb in dec], K=t(K))


def mlp_apply(layers, x, act, precision):
    for j, (w, b) in enumerate(layers):
        x = mm(x, w, precision) + b
        if j < len(layers) - 1:
            x = act(x)
    return x


def dae_loss(params, x, act, precision):
    """The DAE loss of windows x (H + 1, B, dx), as torch_step.dae_loss."""
    H, B, dx = x.shape
    H -= 1
    dz = params["K"].shape[0]
    gamma = (dz / dx) ** 0.5
    act = ACTS[act]
    z = mlp_apply(params["enc"], x.reshape(-1, dx), act, precision).reshape(H + 1, B, dz)
    xr = mlp_apply(params["dec"], z.reshape(-1, dz), act, precision).reshape(H + 1, B, dx)
    zh = [z[0]]
    for _ in range(H):
        zh.append(mm(zh[-1], params["K"], precision))
    zp = jnp.stack(zh[1:])
    xp = mlp_apply(params["dec"], zp.reshape(-1, dz), act, precision).reshape(H, B, dx)

    def mean_norm(d):
        return jnp.sqrt(jnp.sum(d * d, axis=-1)).mean()

    return (mean_norm(x - xr)
            + mean_norm(jnp.concatenate([xr[:1], xp]) - x)
            + gamma * mean_norm(z[1:] - zp) * H / (H + 1))  # dha's: over the (H + 1) B states


def optimizer():
    # torch.optim.Adam's defaults: betas (0.9, 0.999), eps 1e-8 added to sqrt(v_hat), no decay.
    return optax.adam(LR, b1=0.9, b2=0.999, eps=1e-8)


def make_train_step(act, precision, opt):
    """Jitted (params, opt_state, x) -> (params, opt_state, loss); params and opt_state donated."""

    def train_step(params, opt_state, x):
        loss, grads = jax.value_and_grad(dae_loss)(params, x, act, precision)
        updates, opt_state = opt.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    return jax.jit(train_step, donate_argnums=(0, 1))


def step_fn(case, precision):
    key_p, key_x = jax.random.split(jax.random.PRNGKey(0))
    params = init_params(key_p, case)
    x = jax.random.normal(key_x, (case["H"] + 1, case["B"], case["dx"]), F32)
    opt = optimizer()
    return stepper(make_train_step(case["act"], precision, opt), params, opt.init(params), x)


def stepper(train_step, params, opt_state, x):
    """A closure running the jitted `train_step` (params, opt_state, x) -> (params, opt_state,
    loss) on its own state, and the seconds of its first call (which compiles: reported as
    first_call_s, apart from the timed steps)."""
    state = [params, opt_state]

    def step():
        p, s, loss = train_step(state[0], state[1], x)
        loss.block_until_ready()
        state[0], state[1] = p, s

    t = time.perf_counter()
    step()
    return step, time.perf_counter() - t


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


def matmul_rate(precision, m, k, n, seconds):
    ka, kb = jax.random.split(jax.random.PRNGKey(1))
    a, b = jax.random.normal(ka, (m, k), F32), jax.random.normal(kb, (k, n), F32)
    if precision == "bf16":
        a, b = a.astype(BF16), b.astype(BF16)
        f = jax.jit(lambda a, b: jnp.dot(a, b, preferred_element_type=F32))
    else:
        f = jax.jit(lambda a, b: jnp.dot(a, b, precision=jax.lax.Precision.HIGHEST))
    f(a, b).block_until_ready()
    best, t0 = float("inf"), time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        t = time.perf_counter()
        f(a, b).block_until_ready()
        best = min(best, time.perf_counter() - t)
    return 2 * m * k * n / best / 1e9


def main(args):
    precisions = ["f32", "bf16"] if args.precision == "both" else [args.precision]
    out = []
    for name in ["f32", "bf16"]:
        rate = matmul_rate(name, 512, 512, 2048, 1.0)
        out.append(dict(kind="matmul", precision=name, shape="512x512x2048", gflops=rate))
    for cname, case in CASES.items():
        if args.case not in ("all", cname):
            continue
        for precision in precisions:
            step, first_call_s = step_fn(case, precision)
            s, reps = timed(step, args.seconds)
            out.append(
                dict(kind="step", case=cname, model="dae", precision=precision, threads=args.threads,
                     windows_per_s=case["B"] / s, step_ms=s * 1e3, steps_timed=reps,
                     first_call_s=first_call_s)
            )
    for row in out:
        row["framework"] = "jax"
        row["jax"] = jax.__version__
        row["jaxlib"] = jaxlib.__version__
        row["xla_flags"] = os.environ.get("XLA_FLAGS", "")
        row["cpus"] = sorted(os.sched_getaffinity(0))
        if args.json:
            print(json.dumps(row))
        elif row["kind"] == "matmul":
            print(f"jax {row['jax']} {row['precision']} matmul {row['shape']}: {row['gflops']:.1f} GFLOP/s")
        else:
            print(f"jax {row['jax']} {row['case']:<12} dae {row['precision']:<4} threads {row['threads']}  "
                  f"{row['windows_per_s']:>9.0f} windows/s  step {row['step_ms']:.2f} ms  "
                  f"(first call, compiling, {row['first_call_s']:.1f} s)")


if __name__ == "__main__":
    main(_ARGS)
