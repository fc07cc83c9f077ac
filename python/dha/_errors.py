"""The exceptions dha raises: every one a ``dha.Error``, and also the builtin a caller expects."""


class Error(Exception):
    """Base class of every error dha raises. Its message is the one the ``dha`` command line
    prints for the same mistake."""


class ConfigError(Error, ValueError):
    """A job, sweep, argument or array that cannot be used: an unknown field or group, an
    impossible size, an array of the wrong dtype, rank or shape. The message names the field or
    argument."""


class DataError(Error, ValueError):
    """A dataset that is malformed: a non-finite value, a representation that is not one, a
    split too short for its windows. The message names the file or argument."""


class NotFoundError(Error, FileNotFoundError):
    """A file or directory that does not exist: a dataset directory, a model file, a results
    database."""


class ModelFileError(Error, ValueError):
    """A model file that is damaged (its checksums or tensors do not agree with its header) or
    is not a dha model."""


class TrainingError(Error, RuntimeError):
    """Training diverged: the loss became NaN or infinite."""


class UnsupportedError(Error, RuntimeError):
    """This machine cannot run what was asked (bf16 products on a CPU with neither AMX nor
    AVX-512 BF16); another machine may."""


class DatabaseError(Error, RuntimeError):
    """A results database that cannot be read (another schema version, a locked or damaged
    file)."""


class ClusterError(Error, ConnectionError):
    """No coordinator answered, or it refused the request."""


__all__ = [
    "Error",
    "ConfigError",
    "DataError",
    "NotFoundError",
    "ModelFileError",
    "TrainingError",
    "UnsupportedError",
    "DatabaseError",
    "ClusterError",
]
