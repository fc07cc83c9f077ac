"""dha: dynamics harmonic analysis of symmetric robots, from Python.

The same Rust core as the ``dha`` command line: finite groups and their real irreps, isotypic
decompositions and equivariant linear maps; DAE, DAE_aug and equivariant eDAE Koopman models
trained in this process on your own numpy arrays or on the paper's systems, with the CLI's
numbers to the bit; trained models; results databases as pandas DataFrames; sweeps on a cluster.

    >>> import dha
    >>> g = dha.Group("K4xC2")
    >>> ds = dha.Dataset.from_arrays(train, val, test, group="C5", generators=gens, dt=0.01)
    >>> result = dha.train({"model": {"kind": "edae"}}, dataset=ds)
    >>> traj = result.model.predict(x0, steps=100)

Every error is a ``dha.Error`` (configuration and data errors are also ``ValueError``, missing
files ``FileNotFoundError``) carrying the command line's message.
"""
from ._errors import (
    ClusterError,
    ConfigError,
    DatabaseError,
    DataError,
    Error,
    ModelFileError,
    NotFoundError,
    TrainingError,
    UnsupportedError,
)
from . import _dha, _errors
from ._dha import (
    DataCheck,
    Dataset,
    Decomposition,
    EquivariantMaps,
    Group,
    Irrep,
    Model,
    Representation,
    __version__,
    equivariant_basis,
    project_equivariant,
)
from ._cluster import Net, cancel, launch, retry, status
from ._results import metrics, results
from ._train import TrainResult, train

if _dha.release() != __version__:  # pragma: no cover - a broken install
    raise ImportError(f"dha's extension module is release {_dha.release()}, its Python side {__version__}")


def bf16_isa():
    """The instruction set this CPU runs bf16 products on (``"avx512-bf16"``, ``"amx-bf16"``),
    or None when it has neither (a job with ``training.precision = "bf16"`` then raises
    ``dha.UnsupportedError``)."""
    return _dha.bf16_isa()


__all__ = [
    "__version__",
    "Group",
    "Irrep",
    "Representation",
    "Decomposition",
    "EquivariantMaps",
    "equivariant_basis",
    "project_equivariant",
    "Dataset",
    "DataCheck",
    "train",
    "TrainResult",
    "Model",
    "results",
    "metrics",
    "launch",
    "status",
    "cancel",
    "retry",
    "Net",
    "bf16_isa",
    *_errors.__all__,
]
