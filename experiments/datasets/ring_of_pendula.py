#!/usr/bin/env python3
"""A ring of six coupled pendula, D6-symmetric, written as a `trajectories` dataset directory.

Pendulum i hangs at corner i of a regular hexagon and swings tangentially to the ring; angle q_i
is positive counter-clockwise. Neighbours are coupled by torsional springs:

    q_i'' = -w0^2 sin q_i + k (q_{i+1} - 2 q_i + q_{i-1}) - c q_i' + sigma xi_i(t)

The state is [cos q_i, sin q_i, q_i'] for i = 0..5 (18 dimensions). D6 acts on it: the rotation r
moves pendulum i to i + 1; the reflection s maps pendulum i to -i and reverses the swing
(q -> -q), so cos q stays, sin q and q' change sign. The dynamics commute with both.

    python3 experiments/datasets/ring_of_pendula.py OUT_DIR [--train 100] [--seed 0]

writes train.npy (100 trajectories), val.npy (25), test.npy (25) of 200 states each (dt = 0.05 s),
and dataset.json (group D6, the generators, angle-pair observables, no standardisation).
"""

import argparse
import json
import os

import numpy as np

N = 6
W0, K, C, SIGMA = 2.0, 1.5, 0.05, 0.02
DT, SUBSTEPS, STATES = 0.05, 10, 200


def rhs(q, v):
    return v, -W0**2 * np.sin(q) + K * (np.roll(q, -1) - 2 * q + np.roll(q, 1)) - C * v


def trajectory(rng):
    q = rng.uniform(-1.2, 1.2, N)
    v = rng.uniform(-1.0, 1.0, N)
    h = DT / SUBSTEPS
    out = np.empty((STATES, 3 * N))
    for t in range(STATES):
        out[t, 0::3], out[t, 1::3], out[t, 2::3] = np.cos(q), np.sin(q), v
        for _ in range(SUBSTEPS):
            # RK4, with the noise as an impulse per substep.
            k1 = rhs(q, v)
            k2 = rhs(q + h / 2 * k1[0], v + h / 2 * k1[1])
            k3 = rhs(q + h / 2 * k2[0], v + h / 2 * k2[1])
            k4 = rhs(q + h * k3[0], v + h * k3[1])
            q = q + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            v = v + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]) + SIGMA * np.sqrt(h) * rng.standard_normal(N)
    return out


def generators():
    """rho(r), rho(s) as 18x18 signed permutations (dha's D6 generators: r, then s)."""
    r = np.zeros((3 * N, 3 * N))
    s = np.zeros((3 * N, 3 * N))
    for i in range(N):
        for c in range(3):
            r[3 * ((i + 1) % N) + c, 3 * i + c] = 1.0
            s[3 * ((-i) % N) + c, 3 * i + c] = 1.0 if c == 0 else -1.0
    return r, s


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--train", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    rng = np.random.default_rng(a.seed)
    os.makedirs(a.out, exist_ok=True)
    for name, n in [("train", a.train), ("val", 25), ("test", 25)]:
        np.save(os.path.join(a.out, f"{name}.npy"), np.stack([trajectory(rng) for _ in range(n)]))
    r, s = generators()
    meta = {
        "format": 1,
        "name": "ring of six coupled pendula (D6)",
        "dt": DT,
        "group": "D6",
        "representation": {"generators": [r.tolist(), s.tolist()]},
        "val_test_orbit": "absent",
        "standardize": False,
        "observables": [
            {"name": "angles", "start": 0, "end": 18, "kind": "plain"},
        ],
    }
    with open(os.path.join(a.out, "dataset.json"), "w") as f:
        json.dump(meta, f, indent=1)


if __name__ == "__main__":
    main()
