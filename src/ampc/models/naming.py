"""Names and units of a model's states, inputs, parameters and outputs.

Inside:

* :class:`Variables` -- the validated names (Python identifiers, unique across the
  model) and units of every signal of a system, with the axis / column labels
  ``"name [unit]"`` the plots and result tables use.

A system built without names gets the defaults ``x1.., u1.., theta1.., y1..``; units
default to none. The reserved unit key ``time`` gives the unit of the time axis.
"""

from __future__ import annotations

import keyword
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = ["TIME_KEY", "Variables"]

#: The key of :attr:`Variables.units` that holds the unit of time (not a signal name).
TIME_KEY = "time"

_GROUPS = ("states", "inputs", "parameters", "outputs")
_DEFAULT_STEM = {"states": "x", "inputs": "u", "parameters": "theta", "outputs": "y"}


def _names(group: str, given: Sequence[str] | None, n: int) -> tuple[str, ...]:
    """Validated names of ``group`` (``{group[:-1]}_names``), defaults when ``None``."""
    arg = f"{group[:-1]}_names"
    if given is None:
        return tuple(f"{_DEFAULT_STEM[group]}{i + 1}" for i in range(n))
    if isinstance(given, str):
        raise TypeError(f"{arg} must be a list of names, got the string {given!r}")
    names = tuple(given)
    if len(names) != n:
        raise ValueError(f"{arg}: expected {n} names (one per {group[:-1]}), got {len(names)}")
    for name in names:
        if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
            raise ValueError(
                f"{arg}: {name!r} is not a valid name (letters, digits and '_', not starting "
                "with a digit, not a Python keyword)"
            )
        if name == TIME_KEY:
            raise ValueError(f"{arg}: {TIME_KEY!r} is reserved for the time axis")
    return names


@dataclass(frozen=True)
class Variables:
    """Names and units of the signals of one model.

    Attributes
    ----------
    states, inputs, parameters, outputs
        One name per component (Python identifiers, unique across all four groups).
    units
        ``{name: unit}`` for any of the names (and ``"time"``); a name without an entry
        has no unit.
    """

    states: tuple[str, ...]
    inputs: tuple[str, ...]
    parameters: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    units: Mapping[str, str] = field(default_factory=dict)

    @classmethod
    def build(
        cls,
        n_x: int,
        n_u: int,
        n_p: int = 0,
        n_y: int = 0,
        *,
        state_names: Sequence[str] | None = None,
        input_names: Sequence[str] | None = None,
        parameter_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        units: Mapping[str, str] | None = None,
    ) -> Variables:
        """Validated names (defaults where ``None``) and units of a model.

        Raises
        ------
        ValueError
            A name that is not an identifier, a wrong count, a name used twice, or a
            unit for a name the model does not declare.
        TypeError
            Names given as one string, or a unit that is not a string.
        """
        given = dict(zip(_GROUPS, (state_names, input_names, parameter_names, output_names),
                         strict=True))
        sizes = dict(zip(_GROUPS, (n_x, n_u, n_p, n_y), strict=True))
        groups = {g: _names(g, given[g], sizes[g]) for g in _GROUPS}
        seen: dict[str, str] = {}
        for g in _GROUPS:
            for name in groups[g]:
                if name in seen:
                    raise ValueError(
                        f"{g[:-1]}_names: {name!r} is already the name of a "
                        f"{seen[name][:-1]}; every name must be unique"
                    )
                seen[name] = g
        unit_map: dict[str, str] = {}
        for key, unit in dict(units or {}).items():
            if key != TIME_KEY and key not in seen:
                raise ValueError(
                    f"units: {key!r} is not a name of the model (names: "
                    f"{', '.join(seen) or 'none'}; {TIME_KEY!r} is the time axis)"
                )
            if not isinstance(unit, str) or "\n" in unit:
                raise TypeError(f"units[{key!r}] must be a one-line string, got {unit!r}")
            if unit:
                unit_map[key] = unit
        return cls(groups["states"], groups["inputs"], groups["parameters"],
                   groups["outputs"], unit_map)

    def label(self, name: str) -> str:
        """``"name [unit]"`` (``"name"`` without a unit)."""
        unit = self.units.get(name)
        return f"{name} [{unit}]" if unit else name

    @property
    def state_labels(self) -> tuple[str, ...]:
        """Axis labels of the states."""
        return tuple(self.label(n) for n in self.states)

    @property
    def input_labels(self) -> tuple[str, ...]:
        """Axis labels of the inputs."""
        return tuple(self.label(n) for n in self.inputs)

    @property
    def output_labels(self) -> tuple[str, ...]:
        """Axis labels of the outputs."""
        return tuple(self.label(n) for n in self.outputs)

    @property
    def time_label(self) -> str:
        """``"time [unit]"`` (``"time"`` without a unit)."""
        return self.label(TIME_KEY)

    def as_dict(self) -> dict[str, Any]:
        """Plain data (lists and a dict) for result files."""
        return {g: list(getattr(self, g)) for g in _GROUPS} | {"units": dict(self.units)}
