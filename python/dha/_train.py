"""``dha.train``: one job in this process, with a progress bar and the curves as a DataFrame."""
from __future__ import annotations

import json
import os
from typing import Any, Callable, Dict, List, Mapping, Optional, Tuple, Union

from . import _dha
from ._errors import ConfigError
from ._json import dumps

EpochCallback = Callable[[int, Dict[str, float]], Optional[bool]]


class TrainResult:
    """What ``dha.train`` returns.

    Attributes:
        metrics: the result as ``dha train`` prints it (``state_pred_loss``, ``mse``,
            ``pred_loss_per_step``, ``epochs``, ``best_epoch``, ``eigenvalues``, ...).
        history: the learning curves, one row per epoch (``epoch``, ``train_loss`` and its terms,
            and at validation checks ``val_loss`` and its terms; NaN between checks).
        model: the trained model (the parameters of the best validation check, tested).
        spec: the job that ran, every default filled.
    """

    def __init__(self, outcome: Any):
        self.metrics: Dict[str, Any] = json.loads(outcome.result)
        self.spec: Dict[str, Any] = json.loads(outcome.spec)
        self._points: List[Tuple[int, str, float]] = outcome.points
        self.model = outcome.model
        self._history = None

    @property
    def history(self):
        """The learning curves as a pandas DataFrame, one row per epoch."""
        if self._history is None:
            self._history = _history(self._points)
        return self._history

    @property
    def points(self) -> List[Tuple[int, str, float]]:
        """Every metric point ``(step, name, value)`` in order, as ``dha train --metrics`` writes
        them."""
        return list(self._points)

    def __repr__(self) -> str:
        m = self.metrics
        return (
            f"TrainResult({self.spec['model']['kind']}: state_pred_loss {m['state_pred_loss']:.6f}, "
            f"epochs {m['epochs']} (best {m['best_epoch']}), {m['train_seconds']:.1f} s)"
        )


def _history(points: List[Tuple[int, str, float]]):
    import pandas as pd

    names: List[str] = []
    rows: Dict[int, Dict[str, float]] = {}
    for step, name, value in points:
        if name not in names:
            names.append(name)
        rows.setdefault(step, {})[name] = value
    frame = pd.DataFrame([{"epoch": s, **rows[s]} for s in sorted(rows)], columns=["epoch", *names])
    return frame.astype({"epoch": "int64"}) if len(frame) else frame


def _bar(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, unit="epoch", desc="training", dynamic_ncols=True)


def train(
    job: Mapping[str, Any],
    dataset: Optional[Any] = None,
    threads: int = 1,
    on_epoch: Optional[EpochCallback] = None,
    progress: bool = True,
    data_dir: Optional[Union[str, os.PathLike]] = None,
) -> TrainResult:
    """Trains and evaluates one job in this process, as ``dha train JOB.json`` does.

    ``job`` is a dict with exactly the fields of a job file (``system``, ``model``,
    ``training``, ``seed``; anything left out takes the paper's defaults), validated the same
    way with the same messages. With a ``dataset`` (``dha.Dataset``) the job's ``system`` may be
    left out. ``threads`` threads run the matrix products; the numbers do not depend on it. The
    same job and seed give the numbers of ``dha train`` to the bit.

    ``on_epoch(epoch, metrics)`` is called after every epoch with its metric points; returning
    ``False`` stops training as early stopping does (the best validation check so far is
    tested). ``progress`` shows a progress bar (tqdm's; a widget in notebooks). The interpreter
    is released while Rust trains; Ctrl-C stops the run at the next batch and raises
    KeyboardInterrupt.
    """
    if not isinstance(job, Mapping):
        raise ConfigError(
            "job: expected a dict with the fields of a job file: "
            '{"system": {...}, "model": {...}, "training": {...}, "seed": n}'
        )
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ConfigError(f"threads: expected a whole number of threads, at least 1, got {threads!r}")
    if on_epoch is not None and not callable(on_epoch):
        raise ConfigError("on_epoch: expected a function on_epoch(epoch, metrics)")
    job_json = dumps(dict(job), "job")
    spec = json.loads(_dha.resolve_job(job_json, dataset))
    bar = _bar(spec["training"]["epochs"], progress)

    def hook(epoch: int, metrics: List[Tuple[str, float]]) -> Optional[bool]:
        values = dict(metrics)
        if bar is not None:
            bar.update(1)
            shown = {"train": f"{values['train_loss']:.4g}"}
            if "val_loss" in values:
                shown["val"] = f"{values['val_loss']:.4g}"
            bar.set_postfix(shown, refresh=False)
        if on_epoch is not None:
            return on_epoch(epoch, values)
        return None

    try:
        outcome = _dha.train_job(
            job_json, dataset, threads, hook, None if data_dir is None else os.fspath(data_dir)
        )
    finally:
        if bar is not None:
            bar.close()
    return TrainResult(outcome)
