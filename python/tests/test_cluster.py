"""Sweeps on a cluster from Python: a real coordinator and worker process on loopback, the
sweep submitted with dha.launch as a dict, followed to its end, then its failed jobs retried and
a running sweep cancelled, over the protocol and options of the CLI."""
import os
import subprocess
import time

import pytest

import dha
from conftest import free_port


@pytest.fixture
def cluster(tmp_path, dha_bin, data_dir):
    port, ns = free_port(), f"py{os.getpid()}"
    endpoint = f"tcp/127.0.0.1:{port}"
    db = tmp_path / "results.db"
    env = dict(os.environ, DHA_DATA_DIR=str(data_dir), RUST_LOG="warn")
    logs = []

    def start(name, *args):
        log = open(tmp_path / f"{name}.log", "w")
        logs.append((name, tmp_path / f"{name}.log"))
        return subprocess.Popen([dha_bin, *args], stdout=log, stderr=log, env=env)

    coordinator = start("coordinator", "coordinator", "--listen", endpoint, "--db", str(db), "--namespace", ns,
                        "--grace-secs", "1")
    deadline = time.monotonic() + 30
    while not db.exists():
        assert time.monotonic() < deadline, "the coordinator did not create its database"
        time.sleep(0.05)
    worker = start("worker", "worker", "--connect", endpoint, "--namespace", ns, "--slots", "2",
                   "--spool", str(tmp_path / "spool"))
    try:
        yield {"connect": endpoint, "namespace": ns, "timeout": 20}, db
    finally:
        for p in (worker, coordinator):
            p.terminate()
        for p in (worker, coordinator):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        for name, path in logs:
            print(f"----- {name} -----\n{path.read_text()[-3000:]}")


def test_a_sweep_launched_from_python_runs_to_its_end(cluster):
    net, db = cluster
    sweep = {
        "name": "from_python",
        "seeds": [0, 1],
        "base": {
            "system": {"kind": "linear", "group": "C5", "state_dim": 10, "train_ratio": 0.2},
            "model": {"hidden": 20, "layers": 3},
            "training": {"epochs": 2, "batch_size": 256, "eval_horizon": 5, "test_horizon": 10},
        },
        "axes": {"model": ["dae", "edae"]},
    }
    reply = dha.launch(sweep, wait=True, progress=False, estimate=False, **net)
    assert reply == {"sweep": "from_python", "added": 4, "existing": 0}
    # Submitted again: the same jobs, none added.
    assert dha.launch(sweep, estimate=False, **net)["added"] == 0
    s = dha.status(sweep="from_python", **net)
    assert s["sweeps"][0]["counts"]["done"] == 4
    frame = dha.results(db, sweep="from_python")
    assert sorted(frame["model"]) == ["dae", "dae", "edae", "edae"] and set(frame["status"]) == {"done"}
    # The worker computed what this process computes from the same spec.
    row = frame[(frame["model"] == "edae") & (frame["seed"] == 1)].iloc[0]
    spec = dha.Model.from_db(db, int(row["job_id"])).info["header"]["job"]["spec"]
    assert dha.train(spec, progress=False).metrics["state_pred_loss"] == row["state_pred_loss"]


def test_failed_jobs_are_retried_and_a_sweep_is_cancelled(cluster, tmp_path):
    net, _ = cluster
    failing = tmp_path / "failing.toml"
    failing.write_text('name = "failing"\nseeds = [0]\n[base]\nsystem = { kind = "noop", metric_points = 2, fail = "nan" }\n')
    with pytest.raises(dha.Error, match="1 failed"):
        dha.launch(failing, wait=True, progress=False, estimate=False, **net)
    assert dha.retry("failing", **net) == {"sweep": "failing", "changed": 1}
    slow = {"name": "slow", "seeds": list(range(6)), "base": {"system": {"kind": "noop", "sleep_ms": 60000}}}
    dha.launch(slow, estimate=False, **net)
    changed = dha.cancel("slow", **net)["changed"]
    assert changed == 6
    counts = dha.status(sweep="slow", **net)["sweeps"][0]["counts"]
    assert counts["cancelled"] == 6
    with pytest.raises(dha.ClusterError, match="refused"):
        dha.cancel("no_such_sweep", **net)
