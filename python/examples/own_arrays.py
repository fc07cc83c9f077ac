"""Train a DAE and an equivariant eDAE on your own numpy arrays and compare their forecasts.

The data: a ring of 5 identical oscillators, each coupled to its two neighbours, observed as
positions and velocities (|X| = 10). Rotating the ring by one place (a cyclic shift of the
oscillators) maps trajectories to trajectories, so its symmetry group is C5, acting on the
state by a permutation of coordinates. The example draws a little training data (the regime
where symmetry helps most), trains both models with the same budget, and compares forecasts of
held-out trajectories from their first state.

    python examples/own_arrays.py            # seconds
    python examples/own_arrays.py --quick    # a smoke test (what the tests run)
    python examples/own_arrays.py --plot forecasts.png   # with matplotlib installed
"""
import argparse

import numpy as np

import dha


def ring_of_oscillators(rng, n, frames, dt=0.05, n_osc=5, coupling=0.6, damping=0.05, noise=0.02):
    """Trajectories [n, frames, 2 n_osc]: positions then velocities of a ring of coupled
    damped oscillators, integrated with semi-implicit Euler steps and a little process noise."""
    x = np.empty((n, frames, 2 * n_osc))
    q = rng.normal(size=(n, n_osc))
    v = rng.normal(size=(n, n_osc))
    for t in range(frames):
        x[:, t] = np.concatenate([q, v], axis=1)
        force = -q - coupling * (2 * q - np.roll(q, 1, axis=1) - np.roll(q, -1, axis=1)) - damping * v
        v = v + dt * force + noise * np.sqrt(dt) * rng.normal(size=v.shape)
        q = q + dt * v
    return x


def ring_rotation(n_osc=5):
    """The generator of C5 on the state: shift every oscillator one place (positions and
    velocities alike)."""
    shift = np.roll(np.eye(n_osc), 1, axis=0)
    g = np.zeros((2 * n_osc, 2 * n_osc))
    g[:n_osc, :n_osc] = shift
    g[n_osc:, n_osc:] = shift
    return g[None]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a few epochs, for a smoke test")
    parser.add_argument("--plot", metavar="PNG", help="plot a forecast of each model (needs matplotlib)")
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    frames = 120
    train = ring_of_oscillators(rng, 4, frames)
    val = ring_of_oscillators(rng, 4, frames)
    test = ring_of_oscillators(rng, 6, frames)
    data = dha.Dataset.from_arrays(
        train, val, test, group="C5", generators=ring_rotation(), dt=0.05,
        observables=[{"name": "position", "start": 0, "end": 5}, {"name": "velocity", "start": 5, "end": 10}],
    )
    print(data)
    print(data.check(horizon=4, eval_horizon=20, test_horizon=60))

    training = {"epochs": 6 if args.quick else 400, "batch_size": 256, "horizon": 4,
                "eval_horizon": 20, "test_horizon": 60, "patience": 30}
    results = {}
    for kind in ["dae", "edae"]:
        job = {"model": {"kind": kind, "latent_ratio": 2, "hidden": 80, "layers": 3}, "training": training, "seed": 0}
        results[kind] = dha.train(job, dataset=data, progress=not args.quick)

    # Forecast every test trajectory from its first state and measure the error per step.
    x0 = test[:, 0]
    steps = frames - 1
    print(f"\n{'model':6} {'params':>7} {'test state_pred_loss':>21} {'forecast error (mean |x_t - x^_t|) at t = 10, 50, 119':>56}")
    forecasts = {}
    for kind, r in results.items():
        f = r.model.predict(x0, steps)
        forecasts[kind] = f
        err = np.linalg.norm(f - test, axis=2).mean(axis=0)
        print(f"{kind:6} {r.metrics['params']:7d} {r.metrics['state_pred_loss']:21.4f} "
              f"{err[10]:18.4f} {err[50]:18.4f} {err[steps]:18.4f}")

    # The eDAE commutes with the ring's rotation: forecasting the rotated states gives the
    # rotated forecast.
    g = ring_rotation()[0]
    moved = results["edae"].model.predict(x0 @ g.T, steps)
    print(f"\neDAE: max |predict(g x0) - g predict(x0)| = {np.abs(moved - forecasts['edae'] @ g.T).max():.2e}")

    if args.plot:
        try:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
        except ImportError:
            print("matplotlib is not installed: pip install matplotlib to plot")
            return
        t = np.arange(frames) * 0.05
        fig, ax = plt.subplots(figsize=(8, 3.5))
        ax.plot(t, test[0, :, 0], "k", label="recorded")
        for kind, style in [("dae", "--"), ("edae", "-")]:
            ax.plot(t, forecasts[kind][0, :, 0], style, label=kind)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("position of oscillator 1")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"plot written to {args.plot}")


if __name__ == "__main__":
    main()
