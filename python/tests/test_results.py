"""Results databases from Python: the rows of ``dha results --format csv``, a job's curves, its
model; read-only while the database exists beside the coordinator that wrote it."""
import io
import json

import numpy as np
import pandas as pd
import pytest

import dha
from conftest import LINEAR, TRAINING, write_json

SWEEP = f"""
name = "tiny"
seeds = [0, 1]

[base]
system = {{ kind = "linear", group = "C5", state_dim = 10, train_ratio = 0.2 }}
model = {{ hidden = 20, layers = 3 }}
training = {{ epochs = 4, batch_size = 256, eval_horizon = 5, test_horizon = 10 }}

[axes]
model = ["dae", "edae"]
"""


@pytest.fixture(scope="module")
def db(tmp_path_factory, dha_bin, data_dir):
    import os
    import subprocess

    d = tmp_path_factory.mktemp("results")
    (d / "tiny.toml").write_text(SWEEP)
    env = dict(os.environ, DHA_DATA_DIR=str(data_dir))
    p = subprocess.run([dha_bin, "run", str(d / "tiny.toml"), "--workers", "2", "--db", str(d / "results.db"),
                        "--no-figures", "--no-estimate"], capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr
    return d / "results.db"


def test_the_results_are_the_rows_of_dha_results_csv(cli, db):
    frame = dha.results(db)
    csv = pd.read_csv(io.StringIO(cli("results", "--db", db, "--format", "csv").stdout), keep_default_na=False)
    assert list(frame.columns) == list(csv.columns)
    assert len(frame) == len(csv) == 4
    for col in frame.columns:
        for ours, theirs in zip(frame[col], csv[col]):
            if ours is None or ours is pd.NA or (isinstance(ours, float) and np.isnan(ours)):
                assert theirs == "", (col, theirs)
            elif isinstance(ours, (float, np.floating)) and not float(ours).is_integer():
                # The CSV rounds to six decimals (or four significant digits in e-notation).
                assert float(theirs) == pytest.approx(float(ours), rel=1e-4, abs=1e-6), col
            else:
                assert str(theirs) == str(ours) or float(theirs) == float(ours), (col, ours, theirs)
    assert set(frame["status"]) == {"done"}
    assert frame["model_sha256"].notna().all()


def test_filters_and_status_select_as_the_cli_does(cli, db):
    edae = dha.results(db, sweep="tiny", filter={"model": "edae"})
    assert list(edae["model"]) == ["edae", "edae"]
    csv = cli("results", "--db", db, "--filter", "model=edae", "--format", "csv").stdout
    assert len(pd.read_csv(io.StringIO(csv))) == 2
    assert len(dha.results(db, status="failed")) == 0
    with pytest.raises(dha.ConfigError, match="nope"):
        dha.results(db, filter={"nope": 1})


def test_a_jobs_curves_are_those_of_dha_train(cli, db, tmp_path):
    frame = dha.results(db)
    row = frame.iloc[0]
    long = dha.metrics(db, int(row["job_id"]))
    assert set(long.columns) == {"job", "attempt", "step", "name", "value"}
    spec = {"system": {**LINEAR}, "model": {"kind": row["model"], "hidden": 20, "layers": 3},
            "training": {**TRAINING, "epochs": 4}, "seed": int(row["seed"])}
    cli("train", write_json(tmp_path / "job.json", spec), "--metrics", tmp_path / "m.jsonl",
        "--out", tmp_path / "r.json")
    points = sorted((p["step"], p["name"], p["value"]) for p in map(json.loads, (tmp_path / "m.jsonl").read_text().splitlines()))
    assert sorted(zip(long["step"], long["name"], long["value"])) == points
    wide = long.pivot(index="step", columns="name", values="value")
    assert list(wide.index) == [1, 2, 3, 4]
    assert json.loads((tmp_path / "r.json").read_text())["state_pred_loss"] == row["state_pred_loss"]


def test_a_jobs_model_from_the_database_is_the_exported_file(cli, db, tmp_path):
    job_id = int(dha.results(db).iloc[3]["job_id"])
    model = dha.Model.from_db(db, job_id)
    cli("model", "export", "--db", db, "--job", job_id, "--out", tmp_path / "m.safetensors")
    assert model.to_bytes() == (tmp_path / "m.safetensors").read_bytes()
    info = model.info
    assert info["header"]["job"]["spec"]["seed"] in (0, 1)
    analyzed = json.loads(cli("model", "analyze", tmp_path / "m.safetensors").stdout)
    ours = model.spectrum()
    analyzed.pop("model")
    assert ours == analyzed
    x0 = np.random.default_rng(5).normal(size=(3, 10))
    np.save(tmp_path / "x0.npy", x0)
    cli("predict", "--model", tmp_path / "m.safetensors", "--initial", tmp_path / "x0.npy", "--steps", 12,
        "--out", tmp_path / "traj.npy")
    assert np.array_equal(model.predict(x0, 12), np.load(tmp_path / "traj.npy"))
    # Three chunks of 256 states and a part: the CLI's numbers on one thread, three, or one per
    # core (the default).
    x0 = np.random.default_rng(6).normal(size=(600, 10))
    np.save(tmp_path / "x0.npy", x0)
    cli("predict", "--model", tmp_path / "m.safetensors", "--initial", tmp_path / "x0.npy", "--steps", 7,
        "--out", tmp_path / "traj.npy")
    expected = np.load(tmp_path / "traj.npy")
    for threads in (None, 1, 3):
        assert np.array_equal(model.predict(x0, 7, threads=threads), expected), threads
    with pytest.raises(dha.ConfigError, match="threads"):
        model.predict(x0, 7, threads=0)
    with pytest.raises(dha.NotFoundError, match="999"):
        dha.Model.from_db(db, 999)
