"""JAX reference of `dha bench train --model edae`'s step: torch_edae.py's model and loss in JAX.

The model is a dha model file's eDAE (edae_files.py reads it; the files come from one-epoch
`dha train` jobs at the bench's sizes), trained on its Theta coefficients and trivial-subspace
biases, in the same two ways as torch_edae.py:
  - `dense`: escnn's; every step expands each layer into a dense weight in the coordinates where
    its activation is pointwise (`E W E^T`), inside the jitted step, then a dense MLP;
  - `blocks`: dha's; one product per isotypic block, and `|G| x |G|` changes of basis copy by copy
    around the hidden activations.
The loss is dha's (torch_edae.edae_loss), the step one jitted, donating `value_and_grad` and
optax Adam, as jax_step.py's; precisions f32 and bf16 as jax_step.py's (every product on
bf16-rounded operands with f32 accumulation). `--check` compares the variants with each other
and with the validation loss dha recorded for the same parameters.

Run (in the venv of requirements.txt; one thread as `dha bench train --threads 1`):
    taskset -c 1 .venv/bin/python koopman/bench/jax_edae.py --dha target/release/dha --check
    taskset -c 1 .venv/bin/python koopman/bench/jax_edae.py --dha target/release/dha --json
"""

import argparse
import os

from edae_files import add_arguments
from xla_threads import pin_threads


def _cli():
    return add_arguments(argparse.ArgumentParser(description=__doc__.split("\n")[0]))


if __name__ == "__main__":
    _ARGS = _cli().parse_args()
    pin_threads(_ARGS.threads)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.scipy.linalg import block_diag  # noqa: E402

import jax_step  # noqa: E402
from edae_files import JOBS, grid, models, report, run_checks, step_flops, validation_windows  # noqa: E402

ACTS = {"elu": jax.nn.elu, "relu": jax.nn.relu, None: lambda y: y}


class Model:
    """The static structure of the file's eDAE; the parameters are a pytree apart from it."""

    def __init__(self, st, variant, dtype=np.float32):
        self.st, self.variant, self.dtype = st, variant, dtype
        self.layers = st.encoder + [st.koopman] + st.decoder
        self.n_enc = len(st.encoder)
        self.E = jnp.asarray(st.E, dtype)
        self.Q = jnp.asarray(st.Q, dtype)
        self.order = st.Q.shape[0]
        self.to_cm = jnp.asarray(st.copy_major)
        self.from_cm = jnp.asarray(np.argsort(st.copy_major))

    def init(self):
        """The file's parameters: per layer the Theta of every block's endomorphisms and the bias."""
        d = self.dtype
        return [dict(thetas=[[jnp.asarray(t, d) for t in b["thetas"]] for b in layer["blocks"]],
                     bias=jnp.asarray(layer["bias"], d)) for layer in self.layers]

    def blocks(self, layer, p):
        return [sum(jnp.kron(jnp.asarray(psi, self.dtype), t) for psi, t in zip(b["psis"], ts))
                for b, ts in zip(layer["blocks"], p["thetas"])]

    def full_bias(self, layer, p):
        r0, rn = layer["bias_rows"]
        return jnp.pad(p["bias"], (r0, layer["dout"] - r0 - rn))

    def weights(self, params):
        """Per layer what `apply` multiplies by: (W^T, b) dense, or (blocks, b) for blocks."""
        out = []
        for layer, p in zip(self.layers, params):
            mats, b = self.blocks(layer, p), self.full_bias(layer, p)
            if self.variant == "dense":
                w = block_diag(*mats)
                if layer["hidden_out"]:
                    w, b = self.E @ w, self.E @ b
                if layer["hidden_in"]:
                    w = w @ self.E.T
                out.append((w.T, b))
            else:
                out.append((mats, b))
        return out

    def to_elements(self, h, precision):
        n = h.shape[0]
        hc = jnp.take(h, self.to_cm, axis=1).reshape(-1, self.order)
        return jax_step.mm(hc, self.Q.T, precision).reshape(n, -1)

    def from_elements(self, e, precision):
        n = e.shape[0]
        hc = jax_step.mm(e.reshape(-1, self.order), self.Q, precision).reshape(n, -1)
        return jnp.take(hc, self.from_cm, axis=1)

    def apply(self, layers, weights, x, precision):
        for layer, (w, b) in zip(layers, weights):
            act = ACTS[layer["act"]]
            if self.variant == "dense":
                x = act(jax_step.mm(x, w, precision) + b)
            else:
                parts = [jax_step.mm(x[:, blk["rows_in"][0]:sum(blk["rows_in"])], m.T, precision)
                         for blk, m in zip(layer["blocks"], w)]
                y = jnp.concatenate(parts, axis=1) + b
                x = y if layer["act"] is None else self.from_elements(act(self.to_elements(y, precision)), precision)
        return x


def edae_loss(params, model, x, precision):
    """torch_edae.edae_loss in JAX: dha's loss of windows x (H + 1, B, |X|), isotypic coordinates."""
    st = model.st
    H, B, dx = x.shape
    H -= 1
    coef = st.latent_weight * (st.dz / st.dx) ** 0.5
    w = model.weights(params)
    enc, kw, dec = w[:model.n_enc], w[model.n_enc], w[model.n_enc + 1:]
    enc_l, k_l, dec_l = model.layers[:model.n_enc], [model.layers[model.n_enc]], model.layers[model.n_enc + 1:]
    z = model.apply(enc_l, enc, x.reshape(-1, dx), precision).reshape(H + 1, B, st.dz)
    xr = model.apply(dec_l, dec, z.reshape(-1, st.dz), precision).reshape(H + 1, B, dx)
    zh = [z[0]]
    for _ in range(H):
        zh.append(model.apply(k_l, [kw], zh[-1], precision))
    zp = jnp.stack(zh[1:])
    xp = model.apply(dec_l, dec, zp.reshape(-1, st.dz), precision).reshape(H, B, dx)

    def norms(d):
        return jnp.sqrt(jnp.sum(d * d, axis=-1))

    return (norms(x - xr).mean() + norms(jnp.concatenate([xr[:1], xp]) - x).mean()
            + coef * norms(z[1:] - zp).sum() / (B * (H + 1)))


def step_fn(st, variant, precision, H, B):
    model = Model(st, variant)
    params = model.init()
    x = jax.random.normal(jax.random.PRNGKey(0), (H + 1, B, st.dx), jnp.float32)
    opt = jax_step.optimizer()

    def train_step(params, opt_state, x):
        loss, grads = jax.value_and_grad(edae_loss)(params, model, x, precision)
        updates, opt_state = opt.update(grads, opt_state, params)
        return jax_step.optax.apply_updates(params, updates), opt_state, loss

    return jax_step.stepper(jax.jit(train_step, donate_argnums=(0, 1)), params, opt.init(params), x)


def check(st, path, dha, failures):
    def expect(ok, what):
        print(("ok   " if ok else "FAIL ") + what)
        if not ok:
            failures.append(what)

    name = os.path.basename(path)
    x = jax.random.normal(jax.random.PRNGKey(1), (4, 64, st.dx), jnp.float32)
    out = {}
    for variant in ("dense", "blocks"):
        m = Model(st, variant)
        loss, grads = jax.jit(jax.value_and_grad(edae_loss), static_argnums=(1, 3))(m.init(), m, x, "f32")
        out[variant] = (float(loss), jax.tree_util.tree_leaves(grads))
    (ld, gd), (lb, gb) = out["dense"], out["blocks"]
    rel = abs(ld - lb) / abs(ld)
    worst = max(float(jnp.linalg.norm(a - b) / jnp.maximum(jnp.linalg.norm(a), 1e-30)) for a, b in zip(gd, gb))
    expect(rel < 1e-5 and worst < 1e-3,
           f"{name}: blocks has the dense form's loss ({ld:.6f}, rel {rel:.1e}) and gradients (worst tensor rel {worst:.1e})")
    recorded = st.header["record"]["best_val_loss"]
    m = Model(st, "blocks")
    for what, ws in validation_windows(st, dha):
        loss = float(jax.jit(edae_loss, static_argnums=(1, 3))(m.init(), m, jnp.asarray(ws, jnp.float32), "f32"))
        err = abs(loss - recorded) / recorded
        expect(err < 1e-5, f"{name}: the loss of {what} is dha's validation loss "
                           f"({loss:.7f} against {recorded:.7f}, rel {err:.1e})")


def main(args):
    if args.check:
        run_checks(args, check)
    for g, st, _ in models(args):
        H, B = JOBS[g]["H"], JOBS[g]["B"]
        for variant, precision in grid(args):
            step, first_call_s = step_fn(st, variant, precision, H, B)
            s, reps = jax_step.timed(step, args.seconds)
            flops = step_flops(st, variant, H, B)
            row = dict(kind="step", framework="jax", jax=jax.__version__, case=JOBS[g]["case"], group=g,
                       model="edae", variant=variant, precision=precision, threads=args.threads,
                       windows_per_s=B / s, step_ms=s * 1e3, gflops=flops / s / 1e9, steps_timed=reps,
                       first_call_s=first_call_s)
            report(row, args.json, f"  (first call, compiling, {first_call_s:.1f} s)")


if __name__ == "__main__":
    main(_ARGS)
