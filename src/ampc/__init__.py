"""ampc: adaptive and robust model predictive control of uncertain systems.

The package follows the layers of ``docs/architecture.md``: ``sets`` and
``invariance``/``lmi`` (offline set computation) at the bottom, then ``models``,
``estimation``, ``control``, ``sim`` (the closed-loop engine), ``plots``, ``experiments``
(the thesis studies) and ``cli``.
A lower layer never imports a higher one.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("ampc")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0"

__all__ = ["__version__"]
