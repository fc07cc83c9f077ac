#!/usr/bin/env python3
"""The paper's published numbers, as data: every point of Fig. 2(a)-(d) and Fig. 3(a)-(d).

The paper's repository (Danfoa/DynamicsHarmonicsAnalysis) exports every run of every panel in
`data/results/*.csv` (W&B exports: each run's configuration and its `state_pred_loss/test`, and
the per-time-step test error of Fig. 3(b)). This script reads those files at one commit of a
local clone and writes `points.json` beside itself: one entry per point (model, group and x
value of a panel) with the mean, min, max, sample std and count over the paper's runs, the
settings that identify the point (the job fields `dha compare` matches on), the paper's budget,
the source file and the sweep file of ours that reproduces it.

    git clone https://github.com/Danfoa/DynamicsHarmonicsAnalysis /tmp/dha-paper
    python3 experiments/paper/extract.py /tmp/dha-paper          # at the pinned commit

Traps, measured on these files:
- The Fig. 3(a) and 3(c) exports pool the `flat` and `uneven_easy` terrains (168 and 140 rows
  each); only the flat recordings are public, so both terrains are kept as separate points
  and dha's flat runs meet the flat ones.
- Fig. 3(b) and 3(d) (`mini_cheetah_mse_vs_time.csv`, `mini_cheetah_state_mse_units.csv`) are
  runs on `uneven_easy` at 500 epochs and latent ratio 3: no flat run of the paper exists for them.
- The Fig. 2 runs carry no epoch budget; the paper's configuration (`cfg/`) trains 300 epochs
  with early stopping after 50 validation checks (SPEC 7); the mini-cheetah runs carry theirs.
- `linear_C10_C5_state_dim.csv` holds 3 or 4 runs per point, some with seeds beyond 0-3: every
  finished run is kept, as the paper's plot did.
- The paper's synthetic systems are drawn once per (group, state dimension, constraints) by its
  generator (`seed_everything(120)`, dataset paths without a seed): its band is the spread of
  model seeds on one system.

Only the standard library is used; the output is deterministic (sorted, fixed float format).
"""

import csv
import io
import json
import math
import subprocess
import sys
from pathlib import Path

REPOSITORY = "Danfoa/DynamicsHarmonicsAnalysis"
COMMIT = "a38a1aaedcc32a12cc015170498548debb392265"

MODELS = {"DAE": "dae", "DAE-AUG": "dae_aug", "E-DAE": "edae"}

# Fig. 3(d)'s per-observable columns and dha's names for the same observables.
OBSERVABLES = {
    "state_q_err/test": "joint_pos",
    "state_dq_err/test": "joint_vel",
    "state_z_err/test": "base_z",
    "state_base_vel_err/test": "base_vel",
    "state_base_ang_vel_err/test": "base_ang_vel",
    "state_base_ori_err/test": "base_ori",
}

SYNTHETIC_BUDGET = {"epochs": 300, "patience": 50}

# panel, source file, our sweep file, x field in the CSV, our job field for x.
SYNTHETIC = [
    ("fig2a", "linear_C10_C5_sample_eff.csv", "fig2a_sample_efficiency.toml", "system.train_ratio", "system.train_ratio"),
    ("fig2b", "linear_C10_C5_state_dim.csv", "fig2b_state_dimension.toml", "system.state_dim", "system.state_dim"),
    ("fig2c", "linear_C10_C5_obs_state_dim.csv", "fig2c_latent_dimension.toml", "system.obs_state_ratio", "model.latent_ratio"),
    ("fig2d", "linear_C10_C5_noise.csv", "fig2d_noise.toml", "system.noise_level", "system.noise_level"),
]
CHEETAH = [
    ("fig3a", "mini_cheetah_sample_eff_uneven_easy_terrain.csv", "fig3a_sample_efficiency.toml", "system.train_ratio"),
    ("fig3c", "mini_cheetah_obs_state_ratio_uneven_easy_terrain.csv", "fig3c_latent_dimension.toml", "model.latent_ratio"),
]

# The axis names our sweep files use for each job field.
AXIS = {
    "system.group": "group",
    "model.kind": "model",
    "system.train_ratio": "train_ratio",
    "system.state_dim": "state_dim",
    "model.latent_ratio": "latent_ratio",
    "system.noise_level": "noise_level",
    "system.terrain": "terrain",
}


def number(text):
    value = float(text)
    return int(value) if value.is_integer() else value


def summary(values):
    n = len(values)
    mean = sum(values) / n
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1)) if n > 1 else 0.0
    return {"runs": n, "mean": mean, "min": min(values), "max": max(values), "std": std}


class Source:
    def __init__(self, clone):
        self.clone = Path(clone)
        head = subprocess.run(["git", "-C", str(self.clone), "cat-file", "-t", COMMIT], capture_output=True, text=True)
        if head.returncode != 0:
            sys.exit(f"{clone}: commit {COMMIT} is not in this clone; clone {REPOSITORY} there (see --help)")

    def rows(self, name):
        path = f"data/results/{name}"
        out = subprocess.run(["git", "-C", str(self.clone), "show", f"{COMMIT}:{path}"], capture_output=True, text=True)
        if out.returncode != 0:
            sys.exit(f"{path} is not in {REPOSITORY} at {COMMIT}: {out.stderr.strip()}")
        return path, list(csv.DictReader(io.StringIO(out.stdout)))


def point(panel, path, sweep, match, case, budget, metric, values, seeds, note=None):
    entry = {
        "panel": panel,
        "source": path,
        "sweep": f"experiments/sweeps/{sweep}" if sweep else None,
        "case": case,
        "match": match,
        "budget": budget,
        "metric": metric,
        **summary(values),
        "values": sorted(values),
        "seeds": sorted(seeds),
    }
    if note:
        entry["note"] = note
    return entry


def grouped(rows, key):
    groups = {}
    for row in rows:
        groups.setdefault(key(row), []).append(row)
    return groups


def synthetic_points(src):
    points = []
    for panel, name, sweep, x_column, x_field in SYNTHETIC:
        path, rows = src.rows(name)
        for (model, group, x), runs in sorted(
            grouped(rows, lambda r: (r["model.name"], r["system.group"], number(r[x_column]))).items()
        ):
            first = runs[0]
            match = {
                "system.kind": "linear",
                "system.group": group,
                "system.state_dim": number(first["system.state_dim"]),
                "system.noise_level": number(first["system.noise_level"]),
                "system.n_constraints": number(first["system.n_constraints"]),
                "system.train_ratio": number(first["system.train_ratio"]),
                "model.kind": MODELS[model],
                "model.latent_ratio": number(first["system.obs_state_ratio"]),
            }
            assert match[x_field] == x, (panel, match, x)
            for r in runs:
                for field in ("system.state_dim", "system.noise_level", "system.train_ratio", "system.obs_state_ratio"):
                    assert number(r[field]) == number(first[field]), (panel, field)
            case = {"group": group, "model": MODELS[model], AXIS[x_field]: x}
            values = [float(r["state_pred_loss/test"]) for r in runs]
            points.append(
                point(panel, path, sweep, match, case, SYNTHETIC_BUDGET, "state_pred_loss", values, [int(r["seed"]) for r in runs])
            )
    return points


def cheetah_match(row):
    return {
        "system.kind": "mini_cheetah",
        "system.terrain": row["system.terrain"],
        "system.group": row["system.group"],
        "system.train_ratio": number(row["system.train_ratio"]),
        "model.kind": MODELS[row["model.name"]],
        "model.latent_ratio": number(row["system.obs_state_ratio"]),
    }


def cheetah_budget(row):
    return {"epochs": int(row["system.max_epochs"]), "patience": int(row["system.early_stop_epochs"])}


def cheetah_points(src):
    points = []
    not_public = "the paper's uneven_easy recordings are not public; dha's sweeps run the flat ones"
    for panel, name, sweep, x_field in CHEETAH:
        path, rows = src.rows(name)
        rows = [r for r in rows if r["State"] == "finished"]
        for key, runs in sorted(grouped(rows, lambda r: json.dumps(cheetah_match(r), sort_keys=True)).items()):
            match = json.loads(key)
            budgets = {json.dumps(cheetah_budget(r), sort_keys=True) for r in runs}
            assert len(budgets) == 1, (panel, match, budgets)
            case = {"group": match["system.group"], "model": match["model.kind"], AXIS[x_field]: match[x_field]}
            flat = match["system.terrain"] == "flat"
            values = [float(r["state_pred_loss/test"]) for r in runs]
            points.append(
                point(panel, path, sweep if flat else None, match, case, cheetah_budget(runs[0]), "state_pred_loss",
                      values, [int(r["seed"]) for r in runs], None if flat else not_public)
            )
    return points


def units_points(src):
    """Fig. 3(d) (per-observable errors) and Fig. 3(b)'s test errors: uneven_easy, latent ratio 3."""
    path, rows = src.rows("mini_cheetah_state_mse_units.csv")
    note = "uneven_easy at 500 epochs; no flat run of the paper exists for this panel"
    points = []
    for key, runs in sorted(grouped(rows, lambda r: json.dumps(cheetah_match(r), sort_keys=True)).items()):
        match = json.loads(key)
        budget = cheetah_budget(runs[0])
        case = {"group": match["system.group"], "model": match["model.kind"]}
        seeds = [int(r["seed"]) for r in runs]
        points.append(point("fig3b", path, None, match, case, budget, "state_pred_loss",
                            [float(r["state_pred_loss/test"]) for r in runs], seeds, note))
        for column, observable in OBSERVABLES.items():
            points.append(point("fig3d", path, None, match, case, budget, f"observable:{observable}",
                                [float(r[column]) for r in runs], seeds, note))
    return points


def horizon_curves(src):
    """Fig. 3(b): the test error at each prediction time, over the paper's runs."""
    path, rows = src.rows("mini_cheetah_mse_vs_time.csv")
    curves = []
    for (model, group, name), run_rows in sorted(grouped(rows, lambda r: (r["model.name"], r["system.group"], r["Name"])).items()):
        # One run after another, each from time 0.
        runs = []
        for r in run_rows:
            if float(r["time"]) == 0.0:
                runs.append([])
            runs[-1].append((float(r["time"]), float(r["state_pred_loss_t/test"])))
        lengths = {len(r) for r in runs}
        assert len(lengths) == 1, (model, group, lengths)
        terrain = "uneven_easy" if "system.terrain=uneven_easy" in name else "flat"
        epochs = int(name.split("system.max_epochs=")[1].split()[0])
        ratio = int(name.split("-OS:")[1].split("-")[0])
        steps = []
        for t in range(lengths.pop()):
            values = [run[t][1] for run in runs]
            steps.append({"time": runs[0][t][0], **summary(values)})
        curves.append({
            "panel": "fig3b",
            "source": path,
            "match": {
                "system.kind": "mini_cheetah",
                "system.terrain": terrain,
                "system.group": group,
                "system.train_ratio": 1,
                "model.kind": MODELS[model],
                "model.latent_ratio": ratio,
            },
            "budget": {"epochs": epochs, "patience": 30},
            "metric": "state_pred_loss_t",
            "runs": len(runs),
            "steps": steps,
            "note": "uneven_easy at 500 epochs; no flat run of the paper exists for this panel",
        })
    return curves


def main():
    if len(sys.argv) != 2 or sys.argv[1] in ("-h", "--help"):
        print(__doc__)
        sys.exit(0 if len(sys.argv) == 2 else 2)
    src = Source(sys.argv[1])
    points = synthetic_points(src) + cheetah_points(src) + units_points(src)
    out = {
        "about": "The paper's published test errors per point of Fig. 2(a)-(d) and Fig. 3(a)-(d), extracted by "
                 "experiments/paper/extract.py from the repository's W&B exports (data/results/*.csv). "
                 "mean, min, max, std (sample) and runs are over the paper's finished runs of the point.",
        "repository": REPOSITORY,
        "commit": COMMIT,
        "points": points,
        "curves": horizon_curves(src),
    }
    target = Path(__file__).with_name("points.json")
    # One point (and one curve) per line: small diffs when the extraction changes.
    line = lambda v: json.dumps(v, allow_nan=False, separators=(",", ":"))
    head = ",\n".join(f" {line(k)}: {line(out[k])}" for k in ("about", "repository", "commit"))
    text = "{\n" + head + ",\n"
    text += ' "points": [\n' + ",\n".join("  " + line(p) for p in points) + "\n ],\n"
    text += ' "curves": [\n' + ",\n".join("  " + line(c) for c in out["curves"]) + "\n ]\n}\n"
    target.write_text(text)
    panels = {}
    for p in points:
        panels[p["panel"]] = panels.get(p["panel"], 0) + 1
    print(f"{target}: {len(points)} points ({', '.join(f'{k} {v}' for k, v in sorted(panels.items()))}), "
          f"{len(out['curves'])} curves, from {REPOSITORY}@{COMMIT[:7]}")


if __name__ == "__main__":
    main()
