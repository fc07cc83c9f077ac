"""Check that torch_step.py and jax_step.py compute the same DAE loss and the same Adam step.

For each case (synthetic, mini_cheetah, at their full sizes), one numpy generator (seed 0) draws
the parameters (nn.Linear's default distribution, U(-1/sqrt(fan_in), 1/sqrt(fan_in))) and one
batch of windows; the same arrays are loaded into PyTorch (torch_step.build, then copied in) and
JAX (jax_step.params_from_torch_layout). Both sides run their scripts' own code:
torch_step.dae_loss + torch.optim.Adam, and jax_step.dae_loss + jax_step.make_train_step (the
jitted, donating step with optax's Adam).

f32 (asserted):
  - loss: 1e-5 relative, eagerly and inside the jitted step, and again after the Adam step;
  - parameters after one Adam step: 1e-5 relative (per tensor, |p_torch - p_jax| / |p_torch|);
  - gradients: 1e-3 relative per tensor, and the Adam updates (new - old) 1e-2 relative per
    tensor. These are loose on purpose: a ReLU pre-activation within f32 rounding of 0 takes
    the other sign in one framework (in the mini_cheetah batch, PyTorch rounds one decoder
    pre-activation of 6.7e-9 to the wrong side; JAX matches float64), which moves that layer's
    gradient by about 1 / (rows of the batch) = 6e-5; and at the first Adam step
    u = lr g / (|g| + eps) has slope lr / eps at g = 0, so gradients of ~1e-8 that differ by
    rounding give element updates that differ by a good part of lr;
  - Adam itself, element by element: PyTorch's gradients through optax give PyTorch's update
    to 1e-3 lr.
f64 (asserted; both frameworks in float64, where those rounding effects vanish): loss 1e-12,
gradients 1e-9 and parameters after one Adam step 1e-12 relative, updates 1e-6 relative.
bf16 (PyTorch autocast vs JAX's bf16 products): prints the loss difference and asserts only
1e-2 relative: autocast also rounds each linear map's output and the activations to bf16,
which JAX's bf16 mode keeps in f32.

Run (in the venv of requirements.txt; one thread for each framework):
    taskset -c 1 .venv/bin/python koopman/bench/check_same_loss.py
Prints one line per check and exits non-zero if one fails (about a minute on one core).
"""

import os
import sys

# One thread for both frameworks, set before jax is imported (as jax_step.pin_threads(1)).
os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:1])
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=1"
                           " --xla_cpu_multi_thread_eigen=false").strip()
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

import jax_step  # noqa: E402
import torch_step  # noqa: E402

torch.set_num_threads(1)


def numpy_params(rng, case):
    """nn.Linear-layout arrays: enc/dec = [(weight (out, in), bias (out,))], K = weight (dz, dz)."""
    def linear(i, o, bias=True):
        bound = 1.0 / np.sqrt(i)
        w = rng.uniform(-bound, bound, (o, i)).astype(np.float32)
        return (w, rng.uniform(-bound, bound, (o,)).astype(np.float32)) if bias else w

    def mlp(i, o):
        d = jax_step.mlp_dims(i, o)
        return [linear(d[j], d[j + 1]) for j in range(len(d) - 1)]

    dx, dz = case["dx"], case["dz"]
    enc, dec = mlp(dx, dz), mlp(dz, dx)
    K = linear(dz, dz, bias=False)
    return enc, dec, K


def torch_modules(case, enc_np, dec_np, K_np, dtype=torch.float32):
    enc, dec, K = torch_step.build(case)
    enc, dec, K = enc.to(dtype), dec.to(dtype), K.to(dtype)
    with torch.no_grad():
        for seq, arrays in [(enc, enc_np), (dec, dec_np)]:
            linears = [m for m in seq if isinstance(m, torch.nn.Linear)]
            assert len(linears) == len(arrays)
            for m, (w, b) in zip(linears, arrays):
                m.weight.copy_(torch.from_numpy(w))
                m.bias.copy_(torch.from_numpy(b))
        K.weight.copy_(torch.from_numpy(K_np))
    return enc, dec, K


def torch_tensors(enc, dec, K, attr):
    """Parameters (or their .grad) in jax_step's layout (weights (in, out)), as numpy copies."""
    out = []
    for seq in (enc, dec):
        for m in seq:
            if isinstance(m, torch.nn.Linear):
                out += [getattr(m.weight, attr).detach().numpy().T.copy(),
                        getattr(m.bias, attr).detach().numpy().copy()]
    out.append(getattr(K.weight, attr).detach().numpy().T.copy())
    return out


def jax_tensors(params):
    out = []
    for part in ("enc", "dec"):
        for w, b in params[part]:
            out += [np.array(w, copy=True), np.array(b, copy=True)]  # copies: the step donates
    out.append(np.array(params["K"], copy=True))
    return out


NAMES = [f"{part}.{j}.{wb}" for part in ("enc", "dec") for j in range(torch_step.LAYERS) for wb in ("W", "b")] + ["K"]


def rel(a, b):
    return abs(a - b) / max(abs(a), abs(b))


def worst(xs, ys):
    """Largest per-tensor |x - y| / |x| and the tensor's name."""
    return max((np.linalg.norm(x - y) / max(np.linalg.norm(x), 1e-300), n) for x, y, n in zip(xs, ys, NAMES))


def run_both(case_t, case_j, arrays, x_np, dtype):
    """Loss, gradients, one Adam step and the loss after it, in PyTorch and in JAX."""
    np_dtype = np.float64 if dtype == "f64" else np.float32
    enc, dec, K = torch_modules(case_t, *arrays, dtype=torch.float64 if dtype == "f64" else torch.float32)
    x_t = torch.from_numpy(x_np.astype(np_dtype))
    opt_t = torch.optim.Adam(list(enc.parameters()) + list(dec.parameters()) + list(K.parameters()),
                             lr=torch_step.LR)
    loss_t = torch_step.dae_loss(enc, dec, K, x_t, "f32")
    loss_t.backward()
    t = dict(loss=float(loss_t.detach()), grads=torch_tensors(enc, dec, K, "grad"))
    opt_t.step()
    t["after"] = torch_tensors(enc, dec, K, "data")
    with torch.no_grad():
        t["loss_after"] = float(torch_step.dae_loss(enc, dec, K, x_t, "f32"))

    params = jax_step.params_from_torch_layout(*arrays, dtype=np_dtype)
    x_j = jax.numpy.asarray(x_np.astype(np_dtype))
    before = jax_tensors(params)
    loss_j, grads_j = jax.value_and_grad(jax_step.dae_loss)(params, x_j, case_j["act"], "f32")
    j = dict(loss=float(loss_j), grads=jax_tensors(grads_j), before=before)
    opt = jax_step.optimizer()
    train_step = jax_step.make_train_step(case_j["act"], "f32", opt)
    params2, _, loss_step = train_step(params, opt.init(params), x_j)  # params donated
    j.update(loss_step=float(loss_step), after=jax_tensors(params2),
             loss_after=float(jax_step.dae_loss(params2, x_j, case_j["act"], "f32")))
    # Adam alone: PyTorch's gradients through optax.
    upd, _ = opt.update([jax.numpy.asarray(g) for g in t["grads"]],
                        opt.init([jax.numpy.asarray(b) for b in before]))
    j["optax_on_torch_grads"] = [np.asarray(u) for u in upd]
    return t, j


def check_case(cname, failures):
    case_t, case_j = torch_step.CASES[cname], jax_step.CASES[cname]
    assert {k: v for k, v in case_t.items() if k != "act"} == {k: v for k, v in case_j.items() if k != "act"}
    assert case_t["act"].__name__.lower() == case_j["act"], (case_t["act"], case_j["act"])
    rng = np.random.default_rng(0)
    arrays = numpy_params(rng, case_t)
    x_np = rng.standard_normal((case_t["H"] + 1, case_t["B"], case_t["dx"])).astype(np.float32)
    lr = torch_step.LR

    def expect(ok, what):
        print(f"  {'ok  ' if ok else 'FAIL'} {what}")
        if not ok:
            failures.append(f"{cname}: {what}")

    print(f"{cname}: H {case_t['H']}, B {case_t['B']}, dx {case_t['dx']}, dz {case_t['dz']}, {case_j['act']}")
    losses = {}
    for dtype, tol in [("f32", dict(loss=1e-5, grad=1e-3, param=1e-5, upd=1e-2)),
                       ("f64", dict(loss=1e-12, grad=1e-9, param=1e-12, upd=1e-6))]:
        with jax.enable_x64(dtype == "f64"):
            t, j = run_both(case_t, case_j, arrays, x_np, dtype)
        losses[dtype] = (t["loss"], j["loss"])
        r = rel(t["loss"], j["loss"])
        expect(r <= tol["loss"], f"{dtype} loss: torch {t['loss']:.10f}  jax {j['loss']:.10f}  rel {r:.1e} "
                                 f"(<= {tol['loss']:.0e})")
        r = rel(t["loss"], j["loss_step"])
        expect(r <= tol["loss"], f"{dtype} loss in the jitted step: jax {j['loss_step']:.10f}  rel {r:.1e}")
        g = worst(t["grads"], j["grads"])
        expect(g[0] <= tol["grad"], f"{dtype} gradients: worst |g_t - g_j| / |g_t| {g[0]:.1e} ({g[1]}) "
                                    f"(<= {tol['grad']:.0e})")
        p = worst(t["after"], j["after"])
        p_elem = max((np.abs(a - b).max() / lr, n) for a, b, n in zip(t["after"], j["after"], NAMES))
        expect(p[0] <= tol["param"], f"{dtype} one Adam step, parameters: worst |p_t - p_j| / |p_t| {p[0]:.1e} "
                                     f"({p[1]}) (<= {tol['param']:.0e}); largest element difference "
                                     f"{p_elem[0]:.1e} lr ({p_elem[1]})")
        u = worst([a - b for a, b in zip(t["after"], j["before"])], [a - b for a, b in zip(j["after"], j["before"])])
        expect(u[0] <= tol["upd"], f"{dtype} one Adam step, updates (new - old): worst |u_t - u_j| / |u_t| "
                                   f"{u[0]:.1e} ({u[1]}) (<= {tol['upd']:.0e})")
        if dtype == "f32":
            a = max((np.abs((pt - b0) - uo).max() / lr, n)
                    for pt, b0, uo, n in zip(t["after"], j["before"], j["optax_on_torch_grads"], NAMES))
            expect(a[0] <= 1e-3, f"f32 Adam alone (PyTorch's gradients through optax): worst element "
                                 f"|u_torch - u_optax| {a[0]:.1e} lr ({a[1]}) (<= 1e-3 lr)")
        r = rel(t["loss_after"], j["loss_after"])
        expect(r <= tol["loss"], f"{dtype} loss after the step: torch {t['loss_after']:.10f}  "
                                 f"jax {j['loss_after']:.10f}  rel {r:.1e}")

    # bf16: loosely, since the two mixed precisions round differently.
    enc, dec, K = torch_modules(case_t, *arrays)
    with torch.no_grad():
        lb_t = float(torch_step.dae_loss(enc, dec, K, torch.from_numpy(x_np), "bf16"))
    params = jax_step.params_from_torch_layout(*arrays)
    lb_j = float(jax_step.dae_loss(params, jax.numpy.asarray(x_np), case_j["act"], "bf16"))
    r = rel(lb_t, lb_j)
    l32_t, l32_j = losses["f32"]
    expect(r <= 1e-2, f"bf16 loss: torch autocast {lb_t:.6f}  jax {lb_j:.6f}  rel {r:.1e} (<= 1e-2); "
                      f"rel to f32: torch {rel(lb_t, l32_t):.1e}, jax {rel(lb_j, l32_j):.1e}")


def main():
    print(f"torch {torch.__version__}, jax {jax.__version__}, numpy {np.__version__}, "
          f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}, CPUs {sorted(os.sched_getaffinity(0))}")
    failures = []
    for cname in ("synthetic", "mini_cheetah"):
        check_case(cname, failures)
    if failures:
        print(f"{len(failures)} check(s) failed:\n  " + "\n  ".join(failures))
        sys.exit(1)
    print("all checks passed")


if __name__ == "__main__":
    main()
