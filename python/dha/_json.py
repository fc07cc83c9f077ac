"""Python values as JSON text for the Rust side: numpy scalars and arrays become numbers and
lists, so a job written with numpy values validates as a job file would."""
import json
from typing import Any


def _default(value: Any) -> Any:
    item = getattr(value, "item", None)
    if callable(item) and getattr(value, "shape", None) == ():
        return item()
    tolist = getattr(value, "tolist", None)
    if callable(tolist):
        return tolist()
    raise TypeError(f"{type(value).__name__} is not a JSON value")


def dumps(value: Any, what: str) -> str:
    from ._errors import ConfigError

    try:
        return json.dumps(value, default=_default, allow_nan=True)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{what}: {e}") from None
