"""PyTorch reference of `dha bench train --model edae`'s step, built from dha's exported blocks.

The paper's eDAE is escnn's. escnn does not install on this Python (its `lie_learn` and `py3nj`
dependencies need builds that fail here), so this is the same model written in PyTorch from a
dha model file's structured form (docs/model-format.md): the trained parameters are the Theta
coefficients of every isotypic block and the biases of the trivial subspaces; the changes of
basis `E` (hidden isotypic -> group-element coordinates) and the endomorphisms come from the
file. The loss is dha's: reconstruction, state prediction over H steps, and latent prediction
weighted by `latent_weight * sqrt(|Z| / |X|)` (summed over the H steps, divided by (H + 1) B
as dha and the paper's code do), with K's bias.

Two ways of running the same parameters:
  - `dense`: escnn's. Every step expands each layer's coefficients into a dense weight in the
    coordinates where its activation is pointwise (`E W E^T`, escnn's basis expansion), then
    runs a dense MLP. Its products are as wide as the layers.
  - `blocks`: dha's. Each isotypic block is its own product, and the hidden activations change
    basis copy by copy (`|G| x |G|` products over the copies of the regular representation).
Both give the same loss and gradients (`--check` asserts it in float64; that their loss on a
linear job's validation windows is the validation loss dha recorded for the same parameters,
also with the windows moved by every group element; and that their forecasts are
`dha predict`'s for the same file).

The models are dha's at the bench's sizes (`dha bench train`'s cases, hidden 256, 5 layers):
synthetic C10 and C5 (|X| 50, |Z| 150, ELU, H = 2, batch 1024) and the mini-cheetah K4xC2
(|X| 46, |Z| 230, ReLU, H = 30, batch 512). Their files come from `dha train` of one-epoch jobs
(`--dha` names the binary; the files go to `--models`, default a temporary directory). The
windows are distinct random states, as torch_step.py's: the peers' work.

Install: the venv of requirements.txt beside this file (see torch_step.py). Run:
    taskset -c 1 .venv/bin/python koopman/bench/torch_edae.py --dha target/release/dha --check
    taskset -c 1 .venv/bin/python koopman/bench/torch_edae.py --dha target/release/dha --json
"""

import argparse
import os
import subprocess
import sys
import tempfile

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import torch_step  # noqa: E402
from edae_files import JOBS, add_arguments, grid, models, report, run_checks, step_flops, validation_windows  # noqa: E402


class EDAE(torch.nn.Module):
    """The file's eDAE with trainable Theta and biases, run `dense` (escnn) or `blocks` (dha)."""

    def __init__(self, st, variant, dtype=torch.float32, elu="torch"):
        super().__init__()
        self.st, self.variant, self.dtype, self.elu = st, variant, dtype, elu
        self.params = torch.nn.ParameterList()
        self.layers = []
        for layer in st.encoder + [st.koopman] + st.decoder:
            thetas = [[self.param(t) for t in b["thetas"]] for b in layer["blocks"]]
            psis = [[torch.tensor(p, dtype=dtype) for p in b["psis"]] for b in layer["blocks"]]
            self.layers.append(dict(spec=layer, thetas=thetas, psis=psis, bias=self.param(layer["bias"])))
        self.E = torch.tensor(st.E, dtype=dtype)
        self.Q = torch.tensor(st.Q, dtype=dtype)
        self.order = st.Q.shape[0]
        self.to_copy_major = torch.tensor(st.copy_major)
        self.from_copy_major = torch.tensor(np.argsort(st.copy_major))
        n_enc = len(st.encoder)
        self.enc = self.layers[:n_enc]
        self.K = self.layers[n_enc]
        self.dec = self.layers[n_enc + 1:]

    def param(self, array):
        p = torch.nn.Parameter(torch.tensor(np.asarray(array), dtype=self.dtype))
        self.params.append(p)
        return p

    @staticmethod
    def blocks(layer):
        """The layer's block matrices sum_s kron(Psi_s, Theta_s), in row order."""
        out = []
        for b, thetas, psis in zip(layer["spec"]["blocks"], layer["thetas"], layer["psis"]):
            w = sum(torch.kron(p, t) for p, t in zip(psis, thetas))
            out.append((b, w))
        return out

    def full_bias(self, layer):
        spec = layer["spec"]
        r0, rn = spec["bias_rows"]
        return torch.nn.functional.pad(layer["bias"], (r0, spec["dout"] - r0 - rn))

    def dense(self, layer):
        """W (out, in) and b in the coordinates the layer's neighbours' activations are pointwise."""
        spec = layer["spec"]
        w = torch.block_diag(*[w for _, w in self.blocks(layer)])
        assert w.shape == (spec["dout"], spec["din"]), (w.shape, spec["dout"], spec["din"])
        b = self.full_bias(layer)
        if spec["hidden_out"]:
            w, b = self.E @ w, self.E @ b
        if spec["hidden_in"]:
            w = w @ self.E.T
        return w, b

    def expanded(self):
        return [self.dense(layer) for layer in self.layers]

    def to_elements(self, h):
        n = h.shape[0]
        hc = h.index_select(1, self.to_copy_major).reshape(n, -1, self.order)
        return (hc @ self.Q.T).reshape(n, -1)

    def from_elements(self, e):
        n = e.shape[0]
        hc = (e.reshape(n, -1, self.order) @ self.Q).reshape(n, -1)
        return hc.index_select(1, self.from_copy_major)

    def activate(self, name, y):
        if name is None:
            return y
        if name == "relu":
            return torch.relu(y)
        if self.elu == "exp":
            return torch.where(y > 0, y, torch.exp(torch.clamp(y, max=0)) - 1)
        return torch.nn.functional.elu(y)

    def run(self, layers, x, weights):
        """The net `layers` on rows x (n, in), isotypic in and out."""
        for layer, w in zip(layers, weights):
            spec = layer["spec"]
            if self.variant == "dense":
                x = self.activate(spec["act"], torch.nn.functional.linear(x, *w))
            else:
                parts = [x[:, b["rows_in"][0]:sum(b["rows_in"])] @ wb.T for b, wb in w]
                y = torch.cat(parts, dim=1) + self.full_bias(layer)
                x = y if spec["act"] is None else self.from_elements(self.activate(spec["act"], self.to_elements(y)))
        return x

    def weights(self):
        return self.expanded() if self.variant == "dense" else [self.blocks(layer) for layer in self.layers]

    def forward_parts(self, weights):
        n_enc = len(self.enc)
        return weights[:n_enc], weights[n_enc], weights[n_enc + 1:]

    def koopman(self, z, w):
        if self.variant == "dense":
            return torch.nn.functional.linear(z, *w)
        return self.run([self.K], z, [w])


def edae_loss(model, x, precision):
    """dha's loss of windows x (H + 1, B, |X|) in the model's (isotypic) state coordinates."""
    H, B, dx = x.shape
    H -= 1
    st = model.st
    coef = st.latent_weight * (st.dz / st.dx) ** 0.5
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
        enc_w, k_w, dec_w = model.forward_parts(model.weights())
        z = model.run(model.enc, x.reshape(-1, dx), enc_w).reshape(H + 1, B, st.dz)
        xr = model.run(model.dec, z.reshape(-1, st.dz), dec_w).reshape(H + 1, B, dx)
        zh = [z[0]]
        for _ in range(H):
            zh.append(model.koopman(zh[-1], k_w))
        zp = torch.stack(zh[1:])
        xp = model.run(model.dec, zp.reshape(-1, st.dz), dec_w).reshape(H, B, dx)
    if precision == "bf16":
        z, xr, zp, xp = z.float(), xr.float(), zp.float(), xp.float()
    return (
        (x - xr).norm(dim=-1).mean()
        + torch.cat([xr[:1], xp]).sub(x).norm(dim=-1).mean()
        # dha's latent term: the H steps' errors summed over the (H + 1) B window states, as
        # the paper's code averages it (torch_step.py's DAE divides by H B instead).
        + coef * (z[1:] - zp).norm(dim=-1).sum() / (B * (H + 1))
    )


def step_fn(st, variant, precision, H, B, elu="torch"):
    torch.manual_seed(0)
    model = EDAE(st, variant, elu=elu)
    opt = torch.optim.Adam(model.parameters(), lr=torch_step.LR)
    x = torch.randn(H + 1, B, st.dx)

    def step():
        opt.zero_grad(set_to_none=True)
        edae_loss(model, x, precision).backward()
        opt.step()

    return step


def check(st, path, dha, failures):
    """The two variants against each other (float64) and against `dha predict`."""
    def expect(ok, what):
        print(("ok   " if ok else "FAIL ") + what)
        if not ok:
            failures.append(what)

    torch.manual_seed(1)
    H, B = 3, 64
    x = torch.randn(H + 1, B, st.dx, dtype=torch.float64)
    losses, grads = {}, {}
    for variant, elu in (("dense", "torch"), ("blocks", "torch"), ("blocks", "exp")):
        m = EDAE(st, variant, torch.float64, elu)
        loss = edae_loss(m, x, "f64")
        loss.backward()
        losses[variant, elu] = loss.item()
        grads[variant, elu] = [p.grad.clone() for p in m.parameters()]
    name = os.path.basename(path)
    ref = ("dense", "torch")
    for other in (("blocks", "torch"), ("blocks", "exp")):
        rel = abs(losses[ref] - losses[other]) / abs(losses[ref])
        worst = max(((a - b).norm() / max(a.norm(), 1e-300)).item() for a, b in zip(grads[ref], grads[other]))
        tol = 1e-12 if other[1] == "torch" else 1e-9  # exp(y) - 1 against expm1(y): rounding near 0
        expect(rel < tol and worst < 1e3 * tol,
               f"{name}: {other[0]} ({other[1]} ELU) has the dense form's loss ({losses[ref]:.9f}, rel {rel:.1e}) "
               f"and gradients (worst tensor rel {worst:.1e})")

    # The loss itself: the validation loss dha recorded for these parameters (a one-epoch job
    # keeps its only check), recomputed on the job's validation windows, and again on every
    # window moved by every group element (an equivariant model's loss does not change).
    m = EDAE(st, "blocks", torch.float64)
    recorded = st.header["record"]["best_val_loss"]
    for what, ws in validation_windows(st, dha):
        with torch.no_grad():
            loss = edae_loss(m, torch.tensor(ws), "f64").item()
        err = abs(loss - recorded) / recorded
        expect(err < 1e-6, f"{name}: the loss of {what} is dha's validation loss "
                           f"({loss:.8f} against {recorded:.8f}, rel {err:.1e})")

    # Forecasts from states in the dataset's units against dha's own.
    header, tensors = st.header, st.tensors
    std = header.get("standardization")
    mean = tensors[std["mean"]] if std else np.zeros(st.dx)
    scale = tensors[std["std"]] if std else np.ones(st.dx)
    M = tensors[header["isotypic"]["state_basis"]]
    rng = np.random.default_rng(0)
    x0 = mean + scale * rng.standard_normal((16, st.dx))
    steps = 5
    with tempfile.TemporaryDirectory() as d:
        np.save(os.path.join(d, "x0.npy"), x0)
        out = os.path.join(d, "out.npy")
        subprocess.run([dha, "predict", "--model", path, "--initial", os.path.join(d, "x0.npy"), "--steps",
                        str(steps), "--out", out], check=True, stdout=subprocess.DEVNULL)
        ref = np.load(out)
    for variant in ("dense", "blocks"):
        m = EDAE(st, variant, torch.float64)
        with torch.no_grad():
            enc_w, k_w, dec_w = m.forward_parts(m.weights())
            z = m.run(m.enc, torch.tensor(((x0 - mean) / scale) @ M.T), enc_w)
            got = [x0]
            for _ in range(steps):
                z = m.koopman(z, k_w)
                got.append(m.run(m.dec, z, dec_w).numpy() @ M * scale + mean)
        got = np.stack(got, axis=1)
        err = np.abs(got - ref).max() / np.abs(ref).max()
        expect(err < 1e-5, f"{os.path.basename(path)}: {variant} forecasts are dha predict's (max rel {err:.1e})")


def main():
    ap = add_arguments(argparse.ArgumentParser(description=__doc__.split("\n")[0]))
    ap.add_argument("--elu", choices=["torch", "exp"], default="torch",
                    help="torch: F.elu, as the paper's code runs it (on CPU a scalar expm1); "
                         "exp: where(y > 0, y, exp(min(y, 0)) - 1), vectorised")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.check:
        run_checks(args, check)
    for g, st, _ in models(args):
        H, B = JOBS[g]["H"], JOBS[g]["B"]
        for variant, precision in grid(args):
            s, reps = torch_step.timed(step_fn(st, variant, precision, H, B, args.elu), args.seconds)
            flops = step_flops(st, variant, H, B)
            row = dict(kind="step", framework="torch", torch=torch.__version__, case=JOBS[g]["case"], group=g,
                       model="edae", variant=variant, precision=precision, elu=args.elu, threads=args.threads,
                       windows_per_s=B / s, step_ms=s * 1e3, gflops=flops / s / 1e9, steps_timed=reps)
            report(row, args.json)


if __name__ == "__main__":
    main()
