"""Linear models from other libraries: python-control ``StateSpace`` / ``TransferFunction``.

Inside:

* :func:`linear_system` -- a :class:`~ampc.models.LinearParametricSystem` (eq. (3.1)) from
  a python-control model (continuous-time ones sampled exactly by zero-order hold), from
  ``(A, B[, C, D])`` matrices, or from a system (returned as is);
* :func:`is_control_model`, :func:`sampling_period` -- recognise a python-control model
  and read its sampling period without importing python-control.

python-control is optional (``pip install ampc[interop]``); it is imported only when one
of its objects is converted.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ampc._validation import as_scalar
from ampc.models.linear import LinearParametricSystem

__all__ = ["is_control_model", "linear_system", "sampling_period"]


def is_control_model(model: Any) -> bool:
    """True for a python-control ``StateSpace`` or ``TransferFunction``."""
    kind = type(model)
    return kind.__module__.split(".")[0] == "control" and kind.__name__ in (
        "StateSpace", "TransferFunction")


def sampling_period(model: Any) -> float | None:
    """The sampling period of a discrete-time python-control model (``None`` otherwise).

    Raises
    ------
    ValueError
        For a discrete-time model of unspecified period (``dt=True``).
    """
    if not is_control_model(model):
        return None
    dt = model.dt
    if dt is None or (dt is not True and float(dt) == 0.0):
        return None
    if dt is True:
        raise ValueError("the python-control model is discrete-time with an unspecified "
                         "sampling period (dt=True); build it with a numeric dt")
    return float(dt)


def _labels(labels: Sequence[str]) -> list[str] | None:
    """python-control's signal names when they are identifiers (its ``x[0]`` are not)."""
    names = list(labels)
    return names if all(n.isidentifier() for n in names) else None


def linear_system(
    model: Any,
    dt: float | None = None,
    *,
    A_list: Sequence[Any] = (),
    B_list: Sequence[Any] = (),
    method: str = "zoh",
    **names: Any,
) -> LinearParametricSystem:
    """The :class:`~ampc.models.LinearParametricSystem` of a linear model.

    Parameters
    ----------
    model
        * a :class:`~ampc.models.LinearParametricSystem` (returned unchanged; no other
          argument may be given);
        * a python-control ``StateSpace`` or ``TransferFunction`` (converted with
          ``control.ss``): continuous-time (``dt = 0``) it is sampled with period ``dt``
          by :meth:`LinearParametricSystem.from_continuous`; discrete-time its matrices are
          used and ``dt`` must be ``None`` or equal its period. Its signal names are kept
          when they are identifiers (python-control's defaults ``x[0]`` are not);
        * a tuple ``(A, B)`` or ``(A, B, C, D)``: continuous-time when ``dt`` is given,
          discrete-time otherwise.
    dt
        Sampling period of a continuous-time model.
    A_list, B_list
        Uncertain parts ``A_i``, ``B_i`` in the model's own time domain (continuous-time
        ones are sampled with it; see :meth:`LinearParametricSystem.from_continuous` for
        which are exact).
    method
        ``"zoh"`` (exact, default) or ``"euler"`` for a continuous-time model.
    **names
        ``state_names``, ``input_names``, ``parameter_names``, ``output_names``, ``units``.

    Raises
    ------
    TypeError
        For an object that is no linear model.
    ValueError
        For a continuous-time model without ``dt``, a ``dt`` that contradicts a
        discrete model's period, or a parameter dependence ZOH cannot keep affine.
    """
    if isinstance(model, LinearParametricSystem):
        if dt is not None or A_list or B_list or names:
            raise ValueError("model is already a LinearParametricSystem; build it with the "
                             "names and parameters instead of passing them here")
        return model
    continuous: bool
    C: Any
    D: Any
    if is_control_model(model):
        import control

        ss = control.ss(model)
        A, B, C, D = (np.asarray(M, dtype=float) for M in (ss.A, ss.B, ss.C, ss.D))
        for key, labels in (("state_names", ss.state_labels), ("input_names", ss.input_labels),
                            ("output_names", ss.output_labels)):
            if key not in names and _labels(labels) is not None:
                names[key] = _labels(labels)
        period = sampling_period(ss)
        continuous = period is None and ss.dt is not None and ss.isctime()
        if not continuous and period is not None and dt is not None and not np.isclose(
                float(dt), period):
            raise ValueError(f"dt = {dt} contradicts the discrete-time model's period {period}")
        if not continuous:
            dt = None
    elif isinstance(model, tuple) and len(model) in (2, 4):
        A, B = model[0], model[1]
        C, D = (model[2], model[3]) if len(model) == 4 else (None, None)
        continuous = dt is not None
    else:
        raise TypeError(
            "model must be a LinearParametricSystem, a python-control StateSpace or "
            f"TransferFunction, or a tuple (A, B) / (A, B, C, D); got {type(model).__name__}"
        )
    if continuous:
        if dt is None:
            raise ValueError("the model is continuous-time: give the sampling period dt "
                             "(it is sampled by zero-order hold)")
        return LinearParametricSystem.from_continuous(
            A, B, as_scalar("dt", dt, positive=True), C, D, A_list=A_list, B_list=B_list,
            method=method, **names)
    A0 = np.asarray(A, dtype=float)
    B0 = np.asarray(B, dtype=float)
    p = max(len(A_list), len(B_list))
    n_x = A0.shape[0] if A0.ndim == 2 else 1
    n_u = B0.shape[1] if B0.ndim == 2 else 1
    As = tuple(A_list) or (np.zeros((n_x, n_x)),) * p
    Bs = tuple(B_list) or (np.zeros((n_x, n_u)),) * p
    return LinearParametricSystem(A0, As, B0, Bs, C=C, D=D, **names)
