"""Linear systems with affine parametric uncertainty, eq. (3.1), and their plants.

Inside:

* :class:`LinearParametricSystem` -- ``x+ = A(theta) x + B(theta) u (+ w)`` with
  ``A(theta) = A0 + sum_i A_i theta_i`` and ``B(theta) = B0 + sum_i B_i theta_i``
  (Sec. 3.2);
* :class:`LinearParametricPlant` -- a :class:`~ampc.models.base.Plant` holding the
  true parameter (constant ``theta*``, a given sequence, or a seeded generator) and an
  optional seeded additive disturbance;
* :class:`LinearPlant` -- the same plant for a system without uncertain parameters,
  ``x+ = A x + B u + w``;
* :class:`SequencePlant` -- the part both plant classes (linear and nonlinear) share: a
  seeded parameter and disturbance stream following the seed rule;
* :class:`LazySequence` -- the lazy, seeded sequences those streams are.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ampc._validation import as_array, as_matrix, as_scalar, as_seed, as_state_space, as_vector
from ampc.models.base import Plant, seed_rule
from ampc.models.naming import Variables

__all__ = [
    "LazySequence",
    "LinearParametricPlant",
    "LinearParametricSystem",
    "LinearPlant",
    "SequencePlant",
]


def _matrix(name: str, M: Any, shape: tuple[int, int] | None = None) -> np.ndarray:
    """``M`` as a finite matrix; a 1-D array is read as the column when ``shape`` is one."""
    a = as_array(name, M)
    if a.ndim == 1 and shape is not None and shape[1] == 1 and a.size == shape[0]:
        a = a[:, None]
    return as_matrix(name, a, shape)


def _output_matrices(
    C: Any, D: Any, n_x: int, n_u: int
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``(C, D)`` of ``y = C x + D u`` checked (``D`` zero when only ``C`` is given)."""
    if C is None:
        if D is not None:
            raise ValueError("D is given without C (the output map is y = C x + D u)")
        return None, None
    Cm = as_array("C", C)
    if Cm.ndim == 1 and Cm.size == n_x:
        Cm = Cm[None, :]
    Cm = as_matrix("C", Cm, (None, n_x))
    if D is None:
        return Cm, np.zeros((Cm.shape[0], n_u))
    Dm = as_array("D", D)
    if Dm.ndim < 2 and Dm.size == Cm.shape[0] * n_u:
        Dm = Dm.reshape(Cm.shape[0], n_u)
    return Cm, as_matrix("D", Dm, (Cm.shape[0], n_u))


@dataclass(frozen=True)
class LinearParametricSystem:
    """``x+ = A(theta) x + B(theta) u + w``, affine in ``theta`` (eq. (3.1), Sec. 3.2).

    Parameters
    ----------
    A0, B0
        Nominal matrices, ``(n_x, n_x)`` and ``(n_x, n_u)``.
    A_list, B_list
        ``n_theta`` matrices each (equal lengths; empty for a certain system).
    state_names, input_names, parameter_names
        Names of the states, inputs and parameters (identifiers, unique; default
        ``x1.., u1.., theta1..``); they label errors, plots and result columns.
    units
        ``{name: unit}`` for any declared name (and ``"time"``, the unit of ``dt``).
    C, D
        Output map ``y = C x + D u`` recorded by the closed loop (``None``: no output;
        ``D`` defaults to zero).
    output_names
        Names of the outputs (default ``y1..``).

    Attributes
    ----------
    variables
        The validated :class:`~ampc.models.naming.Variables`.
    """

    A0: np.ndarray
    A_list: tuple[np.ndarray, ...]
    B0: np.ndarray
    B_list: tuple[np.ndarray, ...]
    state_names: Sequence[str] | None = field(default=None, compare=False)
    input_names: Sequence[str] | None = field(default=None, compare=False)
    parameter_names: Sequence[str] | None = field(default=None, compare=False)
    units: Mapping[str, str] | None = field(default=None, compare=False)
    C: Any = field(default=None, compare=False, repr=False)
    D: Any = field(default=None, compare=False, repr=False)
    output_names: Sequence[str] | None = field(default=None, compare=False)
    variables: Variables = field(init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        A0, B0 = as_state_space(self.A0, self.B0, ("A0", "B0"))
        n_x, n_u = B0.shape
        A_list = tuple(
            _matrix(f"A_list[{i}]", A, (n_x, n_x)) for i, A in enumerate(self.A_list)
        )
        B_list = tuple(
            _matrix(f"B_list[{i}]", B, (n_x, n_u)) for i, B in enumerate(self.B_list)
        )
        if len(A_list) != len(B_list):
            raise ValueError(
                f"A_list and B_list must have equal lengths (n_theta), "
                f"got {len(A_list)} and {len(B_list)}"
            )
        object.__setattr__(self, "A0", A0)
        object.__setattr__(self, "B0", B0)
        object.__setattr__(self, "A_list", A_list)
        object.__setattr__(self, "B_list", B_list)
        C, D = _output_matrices(self.C, self.D, n_x, n_u)
        object.__setattr__(self, "C", C)
        object.__setattr__(self, "D", D)
        object.__setattr__(self, "variables", Variables.build(
            n_x, n_u, len(A_list), 0 if C is None else C.shape[0],
            state_names=self.state_names, input_names=self.input_names,
            parameter_names=self.parameter_names, output_names=self.output_names,
            units=self.units))

    @classmethod
    def from_continuous(
        cls,
        A: Any,
        B: Any,
        dt: float,
        C: Any = None,
        D: Any = None,
        *,
        A_list: Sequence[Any] = (),
        B_list: Sequence[Any] = (),
        method: str = "zoh",
        **names: Any,
    ) -> LinearParametricSystem:
        """The sampled model of ``xdot = A(theta) x + B(theta) u``, ``y = C x + D u``.

        ``method="zoh"`` (default) is the exact zero-order hold
        (:func:`~ampc.models.discretisation.zero_order_hold`): ``A_d = e^{A dt}``,
        ``B_d(theta) = Gamma (B + sum_i theta_i B_i)`` with ``Gamma = int_0^dt e^{A s} ds``.
        It keeps the affine form (3.1) exactly when only ``B`` is uncertain. With an
        uncertain ``A`` the sampled ``e^{A(theta) dt}`` is not affine in ``theta`` (its
        series has products of the ``A_i``), so ``"zoh"`` refuses; ``method="euler"``
        gives the affine forward-Euler model ``I + dt A(theta)``, ``dt B(theta)`` (an
        approximation, exact only as ``dt -> 0``).

        Parameters
        ----------
        A, B, C, D
            Continuous-time matrices (``C``, ``D``: output map, optional).
        dt
            Sampling period.
        A_list, B_list
            Continuous-time ``A_i``, ``B_i`` of the uncertain parameters (either may be
            empty when the other is given; missing ones are zero).
        method
            ``"zoh"`` or ``"euler"``.
        **names
            ``state_names``, ``input_names``, ``parameter_names``, ``output_names``,
            ``units`` as for the class.

        Raises
        ------
        ValueError
            For ``method="zoh"`` with a non-zero ``A_i`` (the reason is in the message),
            an unknown method, or matrices of the wrong shapes.
        """
        from ampc.models.discretisation import zero_order_hold

        Am, Bm = as_state_space(A, B)
        n_x, n_u = Bm.shape
        h = as_scalar("dt", dt, positive=True)
        As = [_matrix(f"A_list[{i}]", Ai, (n_x, n_x)) for i, Ai in enumerate(A_list)]
        Bs = [_matrix(f"B_list[{i}]", Bi, (n_x, n_u)) for i, Bi in enumerate(B_list)]
        p = max(len(As), len(Bs))
        if As and Bs and len(As) != len(Bs):
            raise ValueError(f"A_list and B_list must have equal lengths (n_theta), "
                             f"got {len(As)} and {len(Bs)}")
        As = As or [np.zeros((n_x, n_x))] * p
        Bs = Bs or [np.zeros((n_x, n_u))] * p
        if method == "zoh":
            uncertain_a = [i for i, Ai in enumerate(As) if np.any(Ai != 0.0)]
            if uncertain_a:
                raise ValueError(
                    f"method='zoh': A_list[{uncertain_a[0]}] is non-zero, and the exact "
                    "sampled matrix e^{A(theta) dt} is not affine in theta (its series has "
                    "products of the A_i), so no model (3.1) is exact; give an uncertain "
                    "B only, or method='euler' for the affine forward-Euler approximation"
                )
            Ad, Gamma_B = zero_order_hold(Am, np.hstack([Bm, *Bs]), h)
            Bd, Bd_list = Gamma_B[:, :n_u], [Gamma_B[:, n_u * (i + 1):n_u * (i + 2)]
                                             for i in range(p)]
            Ad_list = [np.zeros((n_x, n_x))] * p
        elif method == "euler":
            Ad, Bd = np.eye(n_x) + h * Am, h * Bm
            Ad_list, Bd_list = [h * Ai for Ai in As], [h * Bi for Bi in Bs]
        else:
            raise ValueError(f"method must be 'zoh' or 'euler', got {method!r}")
        return cls(Ad, tuple(Ad_list), Bd, tuple(Bd_list), C=C, D=D, **names)

    @property
    def n_y(self) -> int:
        """Output dimension (0 without an output map)."""
        return 0 if self.C is None else int(self.C.shape[0])

    def output(self, x: Any, u: Any) -> np.ndarray | None:
        """``y = C x + D u`` (``None`` without an output map)."""
        if self.C is None:
            return None
        xv = as_vector("x", x, self.n_x, allow_scalar=True)
        uv = as_vector("u", u, self.n_u, allow_scalar=True)
        return self.C @ xv + self.D @ uv

    @property
    def n_x(self) -> int:
        """State dimension."""
        return int(self.A0.shape[0])

    @property
    def n_u(self) -> int:
        """Input dimension."""
        return int(self.B0.shape[1])

    @property
    def n_theta(self) -> int:
        """Number of uncertain parameters."""
        return len(self.A_list)

    def _theta(self, theta: Any) -> np.ndarray:
        if theta is None and self.n_theta == 0:
            return np.zeros(0)
        return as_vector("theta", theta, self.n_theta, allow_scalar=True)

    def A(self, theta: Any) -> np.ndarray:
        """``A(theta) = A0 + sum_i A_i theta_i``."""
        t = self._theta(theta)
        return self.A0 + sum((Ai * ti for Ai, ti in zip(self.A_list, t, strict=True)),
                             np.zeros_like(self.A0))

    def B(self, theta: Any) -> np.ndarray:
        """``B(theta) = B0 + sum_i B_i theta_i``."""
        t = self._theta(theta)
        return self.B0 + sum((Bi * ti for Bi, ti in zip(self.B_list, t, strict=True)),
                             np.zeros_like(self.B0))

    def step(self, x: Any, u: Any, theta: Any, w: Any = None) -> np.ndarray:
        """One step ``A(theta) x + B(theta) u + w`` (eq. (3.1) plus an additive ``w``)."""
        xv = as_vector("x", x, self.n_x, allow_scalar=True)
        uv = as_vector("u", u, self.n_u, allow_scalar=True)
        out = self.A(theta) @ xv + self.B(theta) @ uv
        if w is not None:
            out = out + as_vector("w", w, self.n_x, allow_scalar=True)
        return out

    def regressor(self, x: Any, u: Any) -> np.ndarray:
        """``D(x, u) = [A_1 x + B_1 u, ..., A_p x + B_p u]``, shape ``(n_x, n_theta)``.

        With it ``x+ = A0 x + B0 u + D(x, u) theta`` (the linear-in-theta form the
        estimators of Ch.3 use).
        """
        xv = as_vector("x", x, self.n_x, allow_scalar=True)
        uv = as_vector("u", u, self.n_u, allow_scalar=True)
        if self.n_theta == 0:
            return np.zeros((self.n_x, 0))
        return np.column_stack(
            [Ai @ xv + Bi @ uv for Ai, Bi in zip(self.A_list, self.B_list, strict=True)]
        )

    def vertex_matrices(self, theta_vertices: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(A(theta_j), B(theta_j))`` stacked over the vertices ``theta_j``.

        Shapes ``(n_v, n_x, n_x)`` and ``(n_v, n_x, n_u)``.

        ``theta_vertices`` has shape ``(n_v, n_theta)``; for a polytopic parameter set
        these are the vertices of the polytopic model set (affine dependence).
        """
        V = np.asarray(theta_vertices, dtype=float)
        if V.ndim == 1 and self.n_theta == 1:
            V = V[:, None]
        if V.ndim != 2 or V.shape[1] != self.n_theta or V.shape[0] < 1:
            raise ValueError(
                f"theta_vertices must have shape (n_vertices, {self.n_theta}), got {V.shape}"
            )
        if not np.all(np.isfinite(V)):
            raise ValueError("theta_vertices contains non-finite values")
        return (np.stack([self.A(v) for v in V]), np.stack([self.B(v) for v in V]))


class LazySequence:
    """A seeded sequence ``s_0, s_1, ...`` generated on demand and cached.

    ``source`` is one of

    * ``None`` -- zeros of length ``dim``;
    * a vector of length ``dim`` -- constant;
    * an array ``(T, dim)`` -- given values (``IndexError`` beyond ``T``);
    * an object with ``sample(k, rng)`` -- i.i.d. draws (:mod:`ampc.sim.uncertainty`);
    * an object with ``sequence(steps, rng)`` only (e.g. a drifting parameter) --
      generated in blocks; the block is regenerated from the same seed, so a generator
      whose draws are sequential (all of :mod:`ampc.sim.uncertainty`) gives a
      consistent prefix.

    Values are drawn in index order with the sequence's own generator, so the same seed
    gives the same sequence however it is queried.
    """

    def __init__(self, name: str, source: Any, dim: int) -> None:
        self.name, self.dim = name, int(dim)
        self._kind: str
        self._values: list[np.ndarray] = []
        self._rng = np.random.default_rng()
        self._seed: Any = None
        if source is None:
            self._kind, self._const = "const", np.zeros(self.dim)
        elif hasattr(source, "sample"):
            self._kind = "iid"
        elif hasattr(source, "sequence"):
            self._kind = "block"
        else:
            arr = np.array(source, dtype=float)
            if arr.ndim <= 1:
                self._kind, self._const = "const", as_vector(name, arr.ravel(), self.dim)
            elif arr.ndim == 2 and arr.shape[1] == self.dim and arr.shape[0] >= 1:
                if not np.all(np.isfinite(arr)):
                    raise ValueError(f"{name} contains non-finite values")
                self._kind, self._array = "array", arr
            else:
                raise ValueError(
                    f"{name} must be ({self.dim},), (T, {self.dim}) or a generator, "
                    f"got shape {arr.shape}"
                )
        self.source = source
        if self._kind in ("iid", "block") and getattr(source, "dim", self.dim) != self.dim:
            raise ValueError(f"{name} generator has dim {source.dim}, expected {self.dim}")

    @property
    def constant(self) -> bool:
        """True when every value is the same."""
        return self._kind == "const"

    def reset(self, seed: Any) -> None:
        """Forget the drawn values and re-seed."""
        self._values = []
        # a fixed SeedSequence, so that block regeneration repeats the same prefix
        self._seed = seed if isinstance(seed, np.random.SeedSequence) else (
            np.random.SeedSequence(seed)
        )
        self._rng = np.random.default_rng(self._seed)

    def __getitem__(self, k: int) -> np.ndarray:
        if k < 0:
            raise IndexError(f"{self.name}: negative index {k}")
        if self._kind == "const":
            return self._const.copy()
        if self._kind == "array":
            if k >= self._array.shape[0]:
                raise IndexError(f"{self.name} has {self._array.shape[0]} values, asked for {k}")
            return self._array[k].copy()
        if self._kind == "iid":
            while len(self._values) <= k:
                j = len(self._values)
                self._values.append(
                    as_vector(self.name, np.ravel(self.source.sample(j, self._rng)), self.dim)
                )
        else:
            if len(self._values) <= k:
                n = max(2 * len(self._values), k + 1, 64)
                block = np.asarray(
                    self.source.sequence(n, np.random.default_rng(self._seed)), dtype=float
                )
                if block.shape != (n, self.dim) or not np.all(np.isfinite(block)):
                    raise ValueError(f"{self.name} generator returned a bad block {block.shape}")
                self._values = list(block)
        return self._values[k].copy()


class SequencePlant(Plant):
    """A plant driven by a seeded parameter sequence and an additive disturbance sequence.

    The common part of :class:`LinearParametricPlant` and
    :class:`~ampc.models.nonlinear.NonlinearPlant`: both streams are
    :class:`LazySequence` objects re-seeded together by :meth:`reset`, each from its own
    child of ``SeedSequence(seed_rule(seed, construction seed))``, so the parameter and
    the disturbance are independent and the same seed reproduces the same run.
    Subclasses call :meth:`_init_sequences` and implement :meth:`Plant.step` with
    :meth:`_parameter` and :meth:`disturbance`.
    """

    seed: int | None

    def _init_sequences(
        self,
        parameter_name: str,
        parameter: Any,
        n_parameter: int,
        disturbance: Any,
        n_x: int,
        n_u: int,
        dt: float,
        seed: int | None,
    ) -> None:
        if parameter is None and n_parameter > 0:
            raise ValueError(
                f"{parameter_name} is required for a system with uncertain parameters"
            )
        as_scalar("dt", dt, positive=True)
        self.seed = as_seed("seed", seed)
        self.n_x, self.n_u, self.dt = n_x, n_u, float(dt)
        self._n_parameter = n_parameter
        self._parameters = LazySequence(parameter_name, parameter, n_parameter)
        self._disturbances = LazySequence("disturbance", disturbance, n_x)
        self.reset(None)

    def reset(self, seed: int | None = None) -> None:
        """Re-seed the parameter and disturbance streams (``None``: the construction seed)."""
        s_parameter, s_disturbance = np.random.SeedSequence(seed_rule(seed, self.seed)).spawn(2)
        self._parameters.reset(s_parameter)
        self._disturbances.reset(s_disturbance)

    def _parameter(self, k: int) -> np.ndarray | None:
        return self._parameters[k] if self._n_parameter else None

    def true_parameter(self, k: int) -> np.ndarray | None:
        """The true parameter at step ``k`` (``None`` for a system without parameters)."""
        return self._parameter(k)

    def disturbance(self, k: int) -> np.ndarray:
        """The additive disturbance at step ``k``."""
        return self._disturbances[k]

    def applied_disturbance(self, k: int) -> np.ndarray:
        """The additive disturbance at step ``k`` (:meth:`disturbance`)."""
        return self.disturbance(k)

    @property
    def variables(self) -> Variables:
        """Names and units of the system's signals."""
        return self.system.variables  # type: ignore[attr-defined]

    def output(self, x: np.ndarray, u: np.ndarray) -> np.ndarray | None:
        """The system's output ``y = h(x, u)`` (``None`` without an output map)."""
        return self.system.output(x, u)  # type: ignore[attr-defined]


class LinearParametricPlant(SequencePlant):
    """True linear plant ``x_{k+1} = A(theta_k) x_k + B(theta_k) u_k + w_k`` (eq. (3.1)).

    Parameters
    ----------
    system
        The :class:`LinearParametricSystem`.
    theta_true
        ``theta*`` (constant), a ``(T, n_theta)`` sequence, or a seeded generator
        (``sample(k, rng)`` or ``sequence(steps, rng)``, e.g.
        :class:`ampc.sim.uncertainty.DriftingParameter`).
    disturbance
        ``None`` (no disturbance), a ``(T, n_x)`` array or a generator of ``w_k``.
    dt
        Sampling period reported to the engine.
    seed
        Construction seed: ``reset(None)`` re-seeds with it
        (:func:`~ampc.models.base.seed_rule`); ``None`` draws fresh entropy.

    Notes
    -----
    The parameter and the disturbance use independent streams spawned from the seed of
    :meth:`reset`, so the same seed reproduces the same run.
    """

    def __init__(
        self,
        system: LinearParametricSystem,
        theta_true: Any = None,
        disturbance: Any = None,
        dt: float = 1.0,
        seed: int | None = None,
    ) -> None:
        if not isinstance(system, LinearParametricSystem):
            from ampc.models.interop import is_control_model, linear_system, sampling_period

            if not is_control_model(system):
                raise TypeError("system must be a LinearParametricSystem or a python-control "
                                f"StateSpace/TransferFunction, got {type(system).__name__}")
            model_dt = sampling_period(system)
            system = linear_system(system, dt=dt if model_dt is None else None)
            dt = dt if model_dt is None else model_dt
        self.system = system
        self._init_sequences(
            "theta_true", theta_true, system.n_theta, disturbance,
            system.n_x, system.n_u, dt, seed,
        )

    def step(self, x: np.ndarray, u: np.ndarray, k: int) -> np.ndarray:
        """``A(theta_k) x + B(theta_k) u + w_k``."""
        return self.system.step(x, u, self._parameter(k), self.disturbance(k))

    def trajectory(self, x0: Sequence[float], inputs: np.ndarray) -> np.ndarray:
        """Open-loop states under ``inputs`` ``(K, n_u)`` from ``x0`` (does not re-seed)."""
        U = np.asarray(inputs, dtype=float)
        if U.ndim != 2 or U.shape[1] != self.n_u:
            raise ValueError(f"inputs must have shape (K, {self.n_u}), got {U.shape}")
        X = [as_vector("x0", x0, self.n_x, allow_scalar=True)]
        for k, u in enumerate(U):
            X.append(self.step(X[-1], u, k))
        return np.vstack(X)


class LinearPlant(LinearParametricPlant):
    """True linear plant without uncertain parameters: ``x_{k+1} = A x_k + B u_k + w_k``.

    The certain special case of eq. (3.1) (``n_theta = 0``), e.g. the nominal system of
    Sec. 2.3.1; it is a :class:`LinearParametricPlant` whose system has empty ``A_list``
    and ``B_list``, so :meth:`true_parameter` is ``None``.

    Parameters
    ----------
    A, B
        ``(n_x, n_x)`` and ``(n_x, n_u)`` (a 1-D ``B`` of length ``n_x`` is a column).
    disturbance
        ``None`` (no disturbance), a ``(T, n_x)`` array or a generator of ``w_k``
        (``sample(k, rng)`` / ``sequence(steps, rng)``, :mod:`ampc.sim.uncertainty`).
    dt
        Sampling period reported to the engine.
    seed
        Construction seed (see :func:`~ampc.models.base.seed_rule`).
    """

    def __init__(
        self,
        A: Any,
        B: Any,
        disturbance: Any = None,
        dt: float = 1.0,
        seed: int | None = None,
    ) -> None:
        Am, Bm = as_state_space(A, B)
        super().__init__(
            LinearParametricSystem(Am, (), Bm, ()), None, disturbance=disturbance, dt=dt, seed=seed
        )

    @property
    def A(self) -> np.ndarray:
        """The state matrix."""
        return self.system.A0

    @property
    def B(self) -> np.ndarray:
        """The input matrix."""
        return self.system.B0
