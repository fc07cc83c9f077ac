"""Results databases as pandas DataFrames, read-only (safe while a coordinator writes them)."""
from __future__ import annotations

import json
import os
from typing import Any, Mapping, Optional, Union

from . import _dha
from ._errors import ConfigError
from ._json import dumps

PathLike = Union[str, "os.PathLike[str]"]


def results(
    db: PathLike,
    sweep: Optional[str] = None,
    filter: Optional[Mapping[str, Any]] = None,
    status: Optional[str] = None,
):
    """The jobs of a results database as a pandas DataFrame, one row per job: the columns of
    ``dha results --format csv`` (``job_id``, ``sweep``, ``status``, ``seed``, every job
    parameter, the result's scalars, ``spectral_radius``, ``model_sha256`` (whether it has a
    model), ``resumed``, where it ran (``host``, ``release``, ``isa``, ``threads``),
    ``attempts``, ``worker_id``, ``error``), with the values as stored (not rounded).

    ``sweep`` keeps one sweep; ``filter`` keeps jobs whose parameters equal the values
    (``{"model": "edae", "train_ratio": 0.5}``, any key ``--filter`` takes); ``status`` one of
    ``queued``, ``running``, ``done``, ``failed``, ``cancelled``, and for a model search's
    trials ``paused`` and ``pruned`` (whose rows also have ``bracket``, ``trial``, ``rungs``,
    ``pruned_at_check`` and ``pruned_why``).
    """
    import pandas as pd

    if filter is not None and not isinstance(filter, Mapping):
        raise ConfigError("filter: expected a dict {parameter: value}, e.g. {'model': 'edae'}")
    text = _dha.results_table(
        os.fspath(db), sweep, None if filter is None else dumps(dict(filter), "filter"), status
    )
    table = json.loads(text)
    columns = {}
    for i, name in enumerate(table["columns"]):
        values = [row[i] for row in table["rows"]]
        present = [v for v in values if v is not None]
        if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
            # Whole numbers stay whole where some are missing (pandas' nullable Int64).
            columns[name] = pd.array(values, dtype="Int64")
        elif present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
            columns[name] = pd.array([float("nan") if v is None else float(v) for v in values], dtype="float64")
        else:
            columns[name] = pd.array(values, dtype=object)
    return pd.DataFrame(columns, columns=table["columns"])


def metrics(db: PathLike, job: int, attempt: Optional[int] = None):
    """A job's metric points as a long DataFrame (``job``, ``attempt``, ``step``, ``name``,
    ``value``): those of the attempt whose result was kept, else the latest, or of ``attempt``.
    ``.pivot(index="step", columns="name", values="value")`` gives the curves side by side."""
    import pandas as pd

    if isinstance(job, bool) or not isinstance(job, int):
        raise ConfigError(f"job: expected a job id (int), got {job!r}")
    found = json.loads(_dha.metric_points(os.fspath(db), job, attempt))
    frame = pd.DataFrame(found["points"], columns=["step", "name", "value"])
    frame.insert(0, "attempt", found["attempt"])
    frame.insert(0, "job", job)
    return frame
