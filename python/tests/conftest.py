"""What the tests share: the dha binary they compare with (``DHA_BIN``, set by the workspace's
``tests/python.rs``), the repository's data directory, and small jobs."""
import json
import os
import shutil
import socket
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def dha_bin() -> str:
    path = os.environ.get("DHA_BIN") or shutil.which("dha")
    if not path:
        pytest.fail("set DHA_BIN to the dha binary these tests compare with (tests/python.rs does)")
    return path


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return Path(os.environ.get("DHA_DATA_DIR", ROOT / "data"))


@pytest.fixture
def cli(dha_bin, data_dir):
    """Runs the dha binary; returns its stdout, failing the test with its stderr on error."""

    def run(*args, check=True):
        env = dict(os.environ, DHA_DATA_DIR=str(data_dir))
        p = subprocess.run([dha_bin, *map(str, args)], capture_output=True, text=True, env=env, timeout=600)
        if check and p.returncode != 0:
            pytest.fail(f"dha {' '.join(map(str, args))} failed:\n{p.stderr}")
        return p

    return run


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# Small jobs of the three models: seconds each.
LINEAR = {"kind": "linear", "group": "C5", "state_dim": 10, "train_ratio": 0.2}
TRAINING = {"epochs": 6, "batch_size": 256, "eval_horizon": 5, "test_horizon": 10}


def job(kind: str, seed: int = 3, **training) -> dict:
    return {
        "system": dict(LINEAR),
        "model": {"kind": kind, "hidden": 20, "layers": 3},
        "training": {**TRAINING, **training},
        "seed": seed,
    }


def write_json(path: Path, value) -> Path:
    path.write_text(json.dumps(value))
    return path
