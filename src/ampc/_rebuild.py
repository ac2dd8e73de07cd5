"""Pickling by reconstruction: an object that is stored as the call that built it.

Controllers and optimisation problems hold compiled solvers (CasADi ``nlpsol``, OSQP /
DAQP workspaces) and closures that do not pickle. :class:`RebuiltOnLoad` records the
constructor's arguments and pickles as that call; loading runs the constructor again,
which rebuilds the solvers from the same data (the designs passed in, e.g. terminal
ingredients or a tube problem, are pickled as data and not recomputed). A loaded object
is therefore as constructed: the state a closed loop builds up is cleared by
``reset``, which :func:`ampc.sim.simulate` calls first anyway.
"""

from __future__ import annotations

from typing import Any

__all__ = ["RebuiltOnLoad"]


def _construct(cls: type, args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
    return cls(*args, **kwargs)


class RebuiltOnLoad:
    """Mixin: pickle (and copy) as ``type(self)(*args, **kwargs)`` of the construction."""

    def __new__(cls, *args: Any, **kwargs: Any) -> Any:
        self = super().__new__(cls)
        # the outermost constructor call (a subclass's super().__init__ is not recorded)
        self.__dict__["_construction"] = (args, dict(kwargs))
        return self

    def __reduce__(self) -> tuple[Any, ...]:
        args, kwargs = self.__dict__["_construction"]
        return (_construct, (type(self), args, kwargs))
