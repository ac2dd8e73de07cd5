"""Every plant follows the one seed rule of ``ampc.models.base.seed_rule``.

``reset(s)`` re-seeds with ``s``; ``reset(None)`` re-seeds with the construction seed, so a
plant built with ``seed=s`` repeats the run of ``reset(s)``; a plant built without a seed
draws fresh entropy at every ``reset(None)``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from ampc.models import (
    AffineNonlinearSystem,
    AGVPlant,
    LinearParametricPlant,
    LinearPlant,
    Plant,
    seed_rule,
)
from ampc.models.examples import ch3_linear_example
from ampc.sim.uncertainty import DriftingParameter, UniformBall, UniformBox

EX = ch3_linear_example()


def _linear(seed: int | None) -> Plant:
    drift = DriftingParameter([-0.1, -0.1], [0.1, 0.1], 0.01)
    return LinearParametricPlant(EX.system, drift, disturbance=UniformBall(0.1, 2), seed=seed)


def _certain(seed: int | None) -> Plant:
    return LinearPlant(EX.system.A0, EX.system.B0, disturbance=UniformBall(0.1, 2), seed=seed)


def _nonlinear(seed: int | None) -> Plant:
    from ampc.models import NonlinearPlant

    sys = AffineNonlinearSystem.from_linear(EX.system.A0, EX.system.B0, np.eye(2))
    drift = DriftingParameter([-0.2, -0.2], [0.2, 0.2], 0.004)
    box = UniformBox([-0.01, -0.01], [0.01, 0.01])
    return NonlinearPlant(sys, drift, disturbance=box, seed=seed)


def _agv(seed: int | None) -> Plant:
    return AGVPlant(0.47, disturbance_bound=0.004, seed=seed)


PLANTS: dict[str, Callable[[int | None], Plant]] = {
    "LinearParametricPlant": _linear,
    "LinearPlant": _certain,
    "NonlinearPlant": _nonlinear,
    "AGVPlant": _agv,
}


def _run(plant: Plant, steps: int = 25) -> np.ndarray:
    """A short open-loop run under a fixed input: the trace of the disturbance stream."""
    x = np.zeros(plant.n_x)
    if plant.n_x == 3:
        x = np.array([0.1, -0.2, 0.3])
    u = np.full(plant.n_u, 0.1)
    out = [x]
    for k in range(steps):
        out.append(plant.step(out[-1], u, k))
    return np.array(out)


def test_seed_rule_itself():
    assert seed_rule(None, 7) == 7
    assert seed_rule(3, 7) == 3
    assert seed_rule(None, None) is None
    assert seed_rule(np.int64(2), None) == 2
    with pytest.raises(ValueError, match="seed"):
        seed_rule(-1, None)
    with pytest.raises(ValueError, match="seed"):
        seed_rule(1.5, None)  # type: ignore[arg-type]


@pytest.mark.parametrize("kind", sorted(PLANTS))
def test_reset_none_reuses_the_construction_seed(kind: str):
    make = PLANTS[kind]
    plant = make(11)
    first = _run(plant)  # the constructor resets with its seed
    plant.reset(None)
    again = _run(plant)
    np.testing.assert_array_equal(first, again)
    explicit = make(None)
    explicit.reset(11)
    np.testing.assert_array_equal(first, _run(explicit))  # reset(None) == reset(11)
    plant.reset(12)
    assert not np.array_equal(first, _run(plant))  # another seed, another sequence


@pytest.mark.parametrize("kind", sorted(PLANTS))
def test_unseeded_plant_draws_fresh_entropy(kind: str):
    plant = PLANTS[kind](None)
    a = _run(plant)
    plant.reset(None)
    assert not np.array_equal(a, _run(plant))


@pytest.mark.parametrize("kind", sorted(PLANTS))
@pytest.mark.parametrize("bad", [-1, 2.0, True, "1"])
def test_bad_seed_is_named(kind: str, bad: object):
    with pytest.raises(ValueError, match="seed"):
        PLANTS[kind](bad)  # type: ignore[arg-type]
    plant = PLANTS[kind](0)
    with pytest.raises(ValueError, match="seed"):
        plant.reset(bad)  # type: ignore[arg-type]
