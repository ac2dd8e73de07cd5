"""The plant interface: the true system the closed loop runs against.

See ``docs/architecture.md`` ("Interfaces"). A :class:`Plant` advances the true system;
it holds the true parameters and the seeded disturbance sequence. It lives with the models
because every plant is a model plus its true data; the engine (:mod:`ampc.sim`) is the
only caller of :meth:`Plant.step`.
"""

from __future__ import annotations

import abc

import numpy as np

from ampc._validation import as_seed

__all__ = ["Plant", "seed_rule"]


def seed_rule(seed: int | None, default: int | None) -> int | None:
    """The one seed rule of every plant's :meth:`Plant.reset`.

    ``reset(seed)`` with an integer re-seeds with that integer; ``reset(None)`` re-seeds
    with the seed the plant was constructed with (``default``), so that two runs of the
    same plant object give the same disturbance sequence unless a new seed is asked for.
    A plant constructed with ``seed=None`` draws fresh entropy at every ``reset(None)``.

    Raises
    ------
    ValueError
        When ``seed`` is neither ``None`` nor an integer ``>= 0``.
    """
    return default if as_seed("seed", seed) is None else int(seed)  # type: ignore[arg-type]


class Plant(abc.ABC):
    """The true system: ``x_{k+1} = step(x_k, u_k, k)``.

    Subclasses hold the true parameter(s) and a seeded disturbance sequence; calling
    :meth:`reset` with the same seed reproduces the same run, and ``reset(None)`` follows
    :func:`seed_rule` (the construction seed).
    """

    n_x: int
    n_u: int

    def reset(self, seed: int | None = None) -> None:  # noqa: B027 - optional hook
        """Re-seed the disturbance generator (default: nothing to reset)."""

    @abc.abstractmethod
    def step(self, x: np.ndarray, u: np.ndarray, k: int) -> np.ndarray:
        """Advance the true system one step from state ``x`` under input ``u`` at step ``k``."""

    def true_parameter(self, k: int) -> np.ndarray | None:
        """True parameter at step ``k`` (``None`` when there is none to audit)."""
        return None

    def output(self, x: np.ndarray, u: np.ndarray) -> np.ndarray | None:
        """Measured output ``y = h(x, u)`` recorded by the engine (``None``: none)."""
        return None
