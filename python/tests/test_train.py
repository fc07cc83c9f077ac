"""Training from Python: the CLI's numbers and model files to the bit, own arrays, the
callbacks, Ctrl-C, and a trained eDAE that is equivariant as a black box."""
import json
import os
import signal
import threading
import time

import numpy as np
import pytest

import dha
from conftest import job, write_json


@pytest.mark.parametrize("kind", ["dae", "dae_aug", "edae"])
def test_a_job_gives_the_clis_numbers_and_model_file_to_the_bit(cli, tmp_path, kind):
    spec = job(kind)
    path = write_json(tmp_path / "job.json", spec)
    cli("train", path, "--out", tmp_path / "result.json", "--save-model", tmp_path / "m.safetensors",
        "--metrics", tmp_path / "metrics.jsonl")
    expected = json.loads((tmp_path / "result.json").read_text())
    result = dha.train(spec, progress=False)
    got = dict(result.metrics)
    for r in (got, expected):
        r.pop("train_seconds")
    assert got == expected
    # The model file, byte for byte: parameters, record and provenance.
    assert result.model.to_bytes() == (tmp_path / "m.safetensors").read_bytes()
    # The curves: every metric point dha train --metrics writes.
    points = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [(p["step"], p["name"], p["value"]) for p in points] == [tuple(p) for p in result.points]
    h = result.history
    assert list(h["epoch"]) == list(range(1, spec["training"]["epochs"] + 1))
    train = [p["value"] for p in points if p["name"] == "train_loss"]
    assert list(h["train_loss"]) == train
    assert h["val_loss"].notna().sum() == spec["training"]["epochs"] // 2


def test_the_numbers_do_not_depend_on_the_threads():
    one = dha.train(job("edae"), progress=False)
    two = dha.train(job("edae"), threads=2, progress=False)
    assert one.metrics["state_pred_loss"] == two.metrics["state_pred_loss"]
    assert one.model.to_bytes() == two.model.to_bytes()


def c5_system(rng, n, frames=60):
    """Trajectories of a stable C5-equivariant linear system on two copies of the regular
    representation (a permutation of coordinates), and the generator's matrix."""
    g = dha.Group("C5")
    rep = dha.Representation.direct_sum([g.regular(), g.regular()])
    a = dha.project_equivariant(rng.normal(size=(10, 10)), rep, rep)
    a = 0.97 * a / np.abs(np.linalg.eigvals(a)).max()
    x = np.empty((n, frames, 10))
    x[:, 0] = rng.normal(size=(n, 10))
    for t in range(1, frames):
        x[:, t] = x[:, t - 1] @ a.T + 0.01 * rng.normal(size=(n, 10))
    return x, rep.matrices[g.generators[0]][None]


def own_dataset(rng):
    train, gen = c5_system(rng, 24)
    val, _ = c5_system(rng, 4)
    test, _ = c5_system(rng, 4)
    return dha.Dataset.from_arrays(train, val, test.astype(np.float32), group="C5", generators=gen, dt=0.1,
                                   observables=[("x", 0, 10)])


OWN_TRAINING = {"epochs": 8, "batch_size": 128, "eval_horizon": 8, "test_horizon": 20}


@pytest.mark.parametrize("kind", ["dae", "edae"])
def test_own_arrays_give_the_numbers_of_the_same_data_as_a_dataset_directory(cli, tmp_path, kind):
    ds = own_dataset(np.random.default_rng(7))
    spec = {"model": {"kind": kind, "hidden": 20, "layers": 3, "latent_ratio": 2}, "training": OWN_TRAINING, "seed": 1}
    result = dha.train(spec, dataset=ds, progress=False)
    ds.save(tmp_path / "data")
    assert "dataset" in str(dha.Dataset.open(tmp_path / "data").check(eval_horizon=8, test_horizon=20))
    on_disk = {**spec, "system": {"kind": "trajectories", "path": str(tmp_path / "data")}}
    cli("train", write_json(tmp_path / "job.json", on_disk), "--out", tmp_path / "r.json",
        "--save-model", tmp_path / "m.safetensors")
    expected = json.loads((tmp_path / "r.json").read_text())
    for key in ["state_pred_loss", "mse", "pred_loss_per_step", "epochs", "best_epoch", "best_val_loss",
                "eigenvalues", "observables", "spectral_radius"]:
        assert result.metrics[key] == expected[key], key
    x0 = np.random.default_rng(2).normal(size=(7, 10))
    cli_model = dha.Model.load(tmp_path / "m.safetensors")
    assert np.array_equal(result.model.predict(x0, 15), cli_model.predict(x0, 15))
    # A trajectories system without a path is the dataset's, with its own fields.
    half = dha.train({**spec, "system": {"kind": "trajectories", "train_ratio": 0.5}}, dataset=ds, progress=False)
    assert half.spec["system"]["train_ratio"] == 0.5
    assert half.metrics["state_pred_loss"] != result.metrics["state_pred_loss"]


def test_an_edae_trained_from_python_is_equivariant_as_a_black_box():
    ds = own_dataset(np.random.default_rng(3))
    model = dha.train({"model": {"kind": "edae", "hidden": 20, "layers": 3}, "training": OWN_TRAINING},
                      dataset=ds, progress=False).model
    x0 = np.random.default_rng(4).normal(size=(16, 10))
    rho = model.group_matrices
    base = model.predict(x0, 25)
    scale = np.abs(base).max()
    for g in range(len(rho)):
        moved = model.predict(x0 @ rho[g].T, 25)
        # predict(g x0) = g predict(x0), to float32 rounding of the network's products.
        assert np.abs(moved - base @ rho[g].T).max() <= 1e-5 * scale, g
    # The same for the latent map: enc(g x) = rho_Z(g) enc(x) is linear in enc(x), so decoding
    # the encoded states returns them to rounding.
    z = model.encode(x0)
    assert z.shape == (16, model.latent_dim)
    k, b = model.koopman, model.koopman_bias
    one_step = model.decode(z @ k.T + b)
    np.testing.assert_allclose(one_step, model.predict(x0, 1)[:, 1], atol=1e-5 * scale)
    blocks = model.koopman_blocks()
    assert sum(blk["end"] - blk["start"] for blk in blocks) == model.latent_dim
    off = k.copy()
    for blk in blocks:
        off[blk["start"]:blk["end"], blk["start"]:blk["end"]] = 0
    assert np.abs(off).max() == 0, "K of the eDAE is block diagonal over the isotypic subspaces"


def test_on_epoch_sees_every_epoch_and_can_stop_training():
    seen = []

    def on_epoch(epoch, metrics):
        seen.append((epoch, "val_loss" in metrics))
        return False if epoch == 4 else None

    result = dha.train(job("dae", epochs=50), on_epoch=on_epoch, progress=False)
    assert seen == [(1, False), (2, True), (3, False), (4, True)]
    assert result.metrics["epochs"] == 4 and len(result.history) == 4
    assert result.metrics["best_epoch"] in (2, 4)


def test_an_error_in_on_epoch_stops_training_and_is_raised():
    def on_epoch(epoch, metrics):
        raise RuntimeError(f"stop at {epoch}")

    with pytest.raises(RuntimeError, match="stop at 1"):
        dha.train(job("dae", epochs=50), on_epoch=on_epoch, progress=False)


def test_ctrl_c_stops_training_at_the_next_batch_and_raises_keyboard_interrupt():
    timer = threading.Timer(0.5, lambda: os.kill(os.getpid(), signal.SIGINT))
    start = time.monotonic()
    timer.start()
    with pytest.raises(KeyboardInterrupt):
        dha.train(job("edae", epochs=100000), progress=False)
    assert time.monotonic() - start < 10
    # The interpreter goes on: training again works.
    assert dha.train(job("dae"), progress=False).metrics["epochs"] == 6


def test_a_builtin_dataset_is_the_jobs_system():
    ds = dha.Dataset.linear(group="C5", state_dim=10, train_ratio=0.2)
    spec = job("dae")
    by_dataset = dha.train({k: v for k, v in spec.items() if k != "system"}, dataset=ds, progress=False)
    by_job = dha.train(spec, progress=False)
    assert by_dataset.model.to_bytes() == by_job.model.to_bytes()
    assert ds.train.shape[1:] == (200, 10) and ds.state_dim == 10 and ds.group == "C5"
    assert "isotypic" in str(ds.check())
    cheetah = dha.Dataset.mini_cheetah(group="K4")
    report = cheetah.check().as_dict()
    assert report["state_dim"] == 46 and report["order"] == 4
