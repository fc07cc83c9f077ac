"""The eDAE of a dha model file, for the peer references (torch_edae.py, jax_edae.py); numpy only.

A dha model file's structured form (docs/model-format.md) holds every layer as isotypic blocks:
Theta coefficients per endomorphism of the irrep, biases on the trivial subspace, and the hidden
change of basis E (isotypic -> group-element coordinates). `Structure` reads it; `JOBS` are
one-epoch jobs at `dha bench train`'s sizes whose files `model_file` makes with `dha train`.
"""

import json
import os
import subprocess
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "..", "docs"))

import dha_model  # noqa: E402

# One-epoch jobs at the bench's sizes: only their parameters' structure (and values) are used.
JOBS = {
    "C10": dict(case="synthetic", H=2, B=1024, job={
        "system": {"kind": "linear", "group": "C10", "state_dim": 50, "train_ratio": 0.1},
        "model": {"kind": "edae", "latent_ratio": 3, "hidden": 256, "activation": "elu"},
        "training": {"epochs": 1}, "seed": 0}),
    "C5": dict(case="synthetic", H=2, B=1024, job={
        "system": {"kind": "linear", "group": "C5", "state_dim": 50, "train_ratio": 0.1},
        "model": {"kind": "edae", "latent_ratio": 3, "hidden": 256, "activation": "elu"},
        "training": {"epochs": 1}, "seed": 0}),
    "K4xC2": dict(case="mini_cheetah", H=30, B=512, job={
        "system": {"kind": "mini_cheetah", "terrain": "flat", "group": "K4xC2", "train_ratio": 0.1},
        "model": {"kind": "edae", "latent_ratio": 5, "hidden": 256, "activation": "relu"},
        "training": {"epochs": 1, "horizon": 30, "batch_size": 512}, "seed": 0}),
}


def model_file(dha, directory, group):
    path = os.path.join(directory, f"edae_{group}.safetensors")
    if not os.path.exists(path):
        job = os.path.join(directory, f"edae_{group}.json")
        with open(job, "w") as f:
            json.dump(JOBS[group]["job"], f)
        subprocess.run([dha, "train", job, "--save-model", path, "--out", os.devnull], check=True)
    return path


class Structure:
    """The eDAE of one dha model file: its layers, sizes and the hidden change of basis."""

    def __init__(self, path):
        header, tensors = dha_model.load(path)
        if header["kind"] != "edae":
            raise SystemExit(f"{path}: a {header['kind']} model; this reference runs the eDAE")
        self.header, self.tensors = header, tensors
        iso = header["isotypic"]
        self.E = tensors[iso["hidden_to_elements"]].astype(np.float64)
        self.dx, self.dz = header["sizes"]["state"], header["sizes"]["latent"]
        self.hidden = header["sizes"]["hidden"]
        self.latent_weight = header["config"]["latent_weight"]
        s = header["structured"]
        self.encoder = [self.layer(l, i > 0, i + 1 < len(s["encoder"])) for i, l in enumerate(s["encoder"])]
        self.decoder = [self.layer(l, i > 0, i + 1 < len(s["decoder"])) for i, l in enumerate(s["decoder"])]
        self.koopman = self.layer(s["koopman"], False, False)
        self.Q, self.copy_major = regular_copies(self.E, header["group"]["order"])

    def layer(self, spec, hidden_in, hidden_out):
        d = dict(din=spec["dim_in"], dout=spec["dim_out"], act=spec["activation"], hidden_in=hidden_in,
                 hidden_out=hidden_out, blocks=[], bias_rows=tuple(spec["bias"]["rows"]),
                 bias=self.tensors[spec["bias"]["tensor"]])
        for b in spec["blocks"]:
            k = b["irrep_dim"]
            psis = []
            for entries in b["endomorphisms"]:
                p = np.zeros((k, k))
                for i, j, v in entries:
                    p[int(i), int(j)] = v
                psis.append(p)
            d["blocks"].append(dict(rows_out=tuple(b["rows_out"]), rows_in=tuple(b["rows_in"]), psis=psis,
                                    thetas=[self.tensors[n] for n in b["thetas"]]))
        return d


def regular_copies(E, order):
    """E = hidden_to_elements as copies of one G x G basis Q: element row c G + g of copy c holds
    Q[g, r] in the r-th (ascending) isotypic row of that copy. Returns Q and the isotypic rows in
    copy-major order; raises if E is not of that form."""
    n = E.shape[0]
    copies = n // order
    idx, Q = [], None
    for c in range(copies):
        rows = E[c * order:(c + 1) * order]
        cols = np.flatnonzero(np.abs(rows).max(axis=0) > 0)
        if len(cols) != order:
            raise SystemExit(f"copy {c} of the hidden change of basis touches {len(cols)} rows, not {order}")
        q = rows[:, cols]
        if Q is None:
            Q = q
        elif np.abs(q - Q).max() > 1e-12:
            raise SystemExit("the copies of the hidden change of basis differ")
        idx.extend(cols.tolist())
    rebuilt = np.zeros_like(E)
    for c in range(copies):
        rebuilt[c * order:(c + 1) * order, idx[c * order:(c + 1) * order]] = Q
    if np.abs(rebuilt - E).max() > 1e-12:
        raise SystemExit("the hidden change of basis is not copies of one basis")
    return Q, np.array(idx)


def step_flops(st, variant, H, B):
    """Multiply-adds x 2 x 3 (forward, input and weight gradients) of the step's products, as
    the variant runs them (the expansion and changes of basis included)."""
    def net_macs(layers):
        m = 0
        for layer in layers:
            if variant == "dense":
                m += layer["din"] * layer["dout"]
            else:
                m += sum((b["rows_out"][1]) * (b["rows_in"][1]) for b in layer["blocks"])
                if layer["act"] is not None:
                    m += 2 * st.hidden * st.Q.shape[0]
        return m
    n = B * (H + 1)
    macs = n * net_macs(st.encoder) + (n + B * H) * net_macs(st.decoder) + B * H * net_macs([st.koopman])
    return 6 * macs


def validation_windows(st, dha):
    """For a linear job's model: its validation windows (eval_horizon + 1 states each, every
    start of every validation trajectory, in the model's isotypic coordinates, [H + 1, B, |X|]),
    and the same windows moved by every group element. dha recorded their loss (the only check
    of a one-epoch job) as the model's `best_val_loss`; an equivariant model's loss does not
    change under the group. Other kinds: none (their forecasts are checked instead)."""
    spec = st.header["job"]["spec"]
    s = spec["system"]
    if s["kind"] != "linear":
        return []
    with tempfile.TemporaryDirectory() as d:
        subprocess.run([dha, "data", "export-linear", "--group", s["group"], "--state-dim", str(s["state_dim"]),
                        "--noise-level", str(s["noise_level"]), "--n-constraints", str(s["n_constraints"]),
                        "--data-seed", str(s["data_seed"]), "--out", os.path.join(d, "data")],
                       check=True, stdout=subprocess.DEVNULL)
        val = np.load(os.path.join(d, "data", "val.npy"))
        rep = np.load(os.path.join(d, "data", "rep_state.npy"))
    h = spec["training"]["eval_horizon"]
    M = st.tensors[st.header["isotypic"]["state_basis"]]
    windows = np.stack([tr[t:t + h + 1] for tr in val for t in range(tr.shape[0] - h)], axis=1)
    moved = np.concatenate([windows @ (M @ g).T for g in rep], axis=1)
    return [("its validation windows", windows @ M.T), ("them moved by each group element", moved)]


def add_arguments(ap):
    """The command line torch_edae.py and jax_edae.py share."""
    ap.add_argument("--dha", default="target/release/dha", help="the dha binary that writes the model files")
    ap.add_argument("--models", help="directory of the model files (made there when missing; default a temporary one)")
    ap.add_argument("--group", choices=list(JOBS) + ["all"], default="all")
    ap.add_argument("--variant", choices=["dense", "blocks", "both"], default="both")
    ap.add_argument("--precision", choices=["f32", "bf16", "both"], default="both")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--check", action="store_true", help="check the model against dha and exit")
    ap.add_argument("--json", action="store_true", help="one JSON object per line")
    return ap


def models(args):
    """[(group, Structure, path)] of the run's groups, their files made in `args.models` when
    missing (a temporary directory, kept while `args` lives, when not given)."""
    if args.models is None:
        args._tmp = tempfile.TemporaryDirectory()
        args.models = args._tmp.name
    os.makedirs(args.models, exist_ok=True)
    groups = list(JOBS) if args.group == "all" else [args.group]
    out = []
    for g in groups:
        path = model_file(args.dha, args.models, g)
        out.append((g, Structure(path), path))
    return out


def run_checks(args, check):
    """`check(structure, path, dha, failures)` on every model of the run; exits 1 if one failed."""
    failures = []
    for _, st, path in models(args):
        check(st, path, args.dha, failures)
    sys.exit(1 if failures else 0)


def grid(args):
    """The (variant, precision) pairs to time."""
    variants = ["dense", "blocks"] if args.variant == "both" else [args.variant]
    precisions = ["f32", "bf16"] if args.precision == "both" else [args.precision]
    return [(v, p) for v in variants for p in precisions]


def report(row, as_json, note=""):
    """Prints a timed step's row: as one JSON object, or as a line of text."""
    if as_json:
        print(json.dumps(row), flush=True)
        return
    fw = row["framework"]
    print(f"{fw} {row[fw]} {row['case']:<12} {row['group']:<6} edae {row['variant']:<6} {row['precision']:<4} "
          f"threads {row['threads']}  {row['windows_per_s']:>8.0f} windows/s  step {row['step_ms']:.2f} ms"
          f"  {row['gflops']:.1f} GFLOP/s{note}", flush=True)
