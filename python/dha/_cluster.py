"""Sweeps on a cluster, as ``dha launch``, ``dha status``, ``dha cancel`` and ``dha retry`` run
them: the same protocol, options and credentials."""
from __future__ import annotations

import json
import os
import time
from typing import Any, Dict, List, Mapping, Optional, Sequence, Union

from . import _dha
from ._errors import ConfigError, Error

PathLike = Union[str, "os.PathLike[str]"]


class Net:
    """How to reach a coordinator (the flags of ``dha launch``; the same environment variables
    fill what is not given: ``DHA_CONNECT``, ``DHA_NAMESPACE``, ``DHA_USER``,
    ``DHA_PASSWORD``)."""

    def __init__(
        self,
        connect: Union[None, str, Sequence[str]] = None,
        namespace: Optional[str] = None,
        user: Optional[str] = None,
        password: Optional[str] = None,
        credentials: Optional[PathLike] = None,
        tls_ca: Optional[PathLike] = None,
        zenoh_config: Optional[PathLike] = None,
        timeout: float = 10.0,
    ):
        if connect is None:
            connect = os.environ.get("DHA_CONNECT")
        self.connect: List[str] = [] if connect is None else [connect] if isinstance(connect, str) else list(connect)
        self.namespace = namespace or os.environ.get("DHA_NAMESPACE") or "default"
        if credentials is None and user is None and password is None:
            user, password = os.environ.get("DHA_USER"), os.environ.get("DHA_PASSWORD")
        self.user, self.password = user, password
        self.credentials = None if credentials is None else os.fspath(credentials)
        self.tls_ca = None if tls_ca is None else os.fspath(tls_ca)
        self.zenoh_config = None if zenoh_config is None else os.fspath(zenoh_config)
        self.timeout = float(timeout)

    def __repr__(self) -> str:
        return f"Net(connect={self.connect!r}, namespace={self.namespace!r})"


def _net(kwargs: Mapping[str, Any]) -> Net:
    try:
        return Net(**kwargs)
    except TypeError as e:
        raise ConfigError(str(e)) from None


def _sweep_text(sweep: Union[PathLike, Mapping[str, Any]]) -> tuple:
    """A sweep file's name and text, or the TOML of a dict with a sweep file's content."""
    if isinstance(sweep, Mapping):
        return "<dict>", _toml(dict(sweep))
    path = os.fspath(sweep)
    try:
        with open(path, encoding="utf-8") as f:
            return path, f.read()
    except FileNotFoundError:
        from ._errors import NotFoundError

        raise NotFoundError(f"cannot read {path}: no such file") from None


def _toml(value: Dict[str, Any]) -> str:
    """A sweep file's TOML for a dict of its content (tables, arrays, inline tables)."""

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v) if not isinstance(v, float) or v == v else "nan"
        if isinstance(v, str):
            return json.dumps(v)
        item = getattr(v, "item", None)
        if callable(item):
            return scalar(item())
        if isinstance(v, Mapping):
            return "{ " + ", ".join(f"{json.dumps(str(k))} = {scalar(x)}" for k, x in v.items()) + " }"
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        raise ConfigError(f"sweep: {type(v).__name__} is not a TOML value")

    lines: List[str] = []
    tables: List[str] = []
    for key, v in value.items():
        if isinstance(v, Mapping) and all(isinstance(x, Mapping) for x in v.values()) and v:
            # A table of tables ([cases.a], [cases.b]).
            for sub, t in v.items():
                tables.append(f"[{key}.{sub}]")
                tables.extend(f"{json.dumps(str(k))} = {scalar(x)}" for k, x in t.items())
        elif isinstance(v, Mapping):
            tables.append(f"[{key}]")
            tables.extend(f"{json.dumps(str(k))} = {scalar(x)}" for k, x in v.items())
        else:
            lines.append(f"{key} = {scalar(v)}")
    return "\n".join(lines + tables) + "\n"


def launch(
    sweep: Union[PathLike, Mapping[str, Any]],
    wait: bool = False,
    estimate: bool = True,
    progress: bool = True,
    data_dir: Optional[PathLike] = None,
    **net: Any,
) -> Dict[str, Any]:
    """Submits a sweep to a running coordinator (``dha launch``): a sweep file's path, or a dict
    with the same content (``{"name": ..., "seeds": [...], "base": {...}, "axes": {...}}``).
    Returns the coordinator's reply (``sweep``, ``added``, ``existing``). With ``estimate`` the
    sweep's cost on this machine is estimated and sent with it (the dashboard's time left).
    With ``wait`` it shows progress until the sweep ends and raises when jobs failed.

    Network keywords (as ``dha launch``'s flags): ``connect`` (``"tcp/HOST:7447"``),
    ``namespace``, ``user`` and ``password`` or ``credentials`` (a file ``user:password``),
    ``tls_ca``, ``zenoh_config``, ``timeout`` (seconds).
    """
    n = _net(net)
    name, source = _sweep_text(sweep)
    estimates: List[float] = []
    if estimate:
        estimates, _summary = _dha.estimate(name, source, None if data_dir is None else os.fspath(data_dir))
    reply = json.loads(_dha.submit(n, name, source, estimates))
    if wait:
        _wait(n, reply["sweep"], progress)
    return reply


def _wait(n: Net, sweep: str, progress: bool) -> None:
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(desc=sweep, unit="job")
    try:
        while True:
            s = status(sweep=sweep, **vars(n))
            found = s["sweeps"]
            if not found:
                raise Error(f"the coordinator does not know sweep `{sweep}` any more")
            c = found[0]["counts"]
            total = sum(c.values())
            # A search's pruned trials are finished; its paused ones wait for a decision.
            finished = c.get("done", 0) + c.get("failed", 0) + c.get("cancelled", 0) + c.get("pruned", 0)
            if bar is not None:
                bar.total = total
                bar.n = finished
                bar.set_postfix({k: v for k, v in c.items() if v}, refresh=True)
            if finished == total:
                if c.get("failed", 0) or c.get("cancelled", 0):
                    raise Error(
                        f"sweep {sweep} finished with {c.get('failed', 0)} failed and "
                        f"{c.get('cancelled', 0)} cancelled jobs; see dha.results(db, sweep, status='failed') "
                        f"and dha.retry({sweep!r})"
                    )
                return
            time.sleep(0.5)
    finally:
        if bar is not None:
            bar.close()


def status(sweep: Optional[str] = None, **net: Any) -> Dict[str, Any]:
    """The coordinator's status (``dha status``): every sweep's job counts, workers and the
    model store, or one sweep's."""
    return json.loads(_dha.status(_net(net), sweep))


def cancel(sweep: str, **net: Any) -> Dict[str, Any]:
    """Cancels a sweep's queued and running jobs (``dha cancel``)."""
    return json.loads(_dha.cancel(_net(net), sweep))


def retry(sweep: str, include_cancelled: bool = False, **net: Any) -> Dict[str, Any]:
    """Queues a sweep's failed jobs again (``dha retry``; cancelled ones too with
    ``include_cancelled``)."""
    return json.loads(_dha.retry(_net(net), sweep, include_cancelled))
