"""dha: dynamics harmonic analysis of symmetric robots."""
from ._dha import __version__

__all__ = ["__version__"]
