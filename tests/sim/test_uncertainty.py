"""Tests of the seeded bounded generators in :mod:`ampc.sim.uncertainty`."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ampc.sim.uncertainty import (
    DriftingParameter,
    UniformBall,
    UniformBox,
    UserSequence,
    VertexSwitching,
    ZeroSequence,
    as_rng,
)

seeds = st.integers(0, 2**32 - 1)
dims = st.integers(1, 5)
pos = st.floats(1e-3, 10.0)


@settings(max_examples=40, deadline=None)
@given(seed=seeds, dim=dims, half=pos, shift=st.floats(-5, 5))
def test_box_stays_in_bound(seed, dim, half, shift):
    g = UniformBox(np.full(dim, shift - half), np.full(dim, shift + half))
    s = g.sequence(50, seed)
    assert s.shape == (50, dim)
    assert np.all(g.contains(s, 0.0))


@settings(max_examples=40, deadline=None)
@given(seed=seeds, dim=dims, r=pos)
def test_ball_stays_in_bound(seed, dim, r):
    c = np.linspace(-1, 1, dim)
    g = UniformBall(r, dim, center=c)
    s = g.sequence(50, seed)
    assert np.all(np.linalg.norm(s - c, axis=1) <= r * (1 + 1e-12))


def test_ball_is_uniform_by_volume():
    # P(||d|| <= r/2) = 2^-dim for a uniform ball
    s = UniformBall(1.0, 3).sequence(20000, 1)
    frac = np.mean(np.linalg.norm(s, axis=1) <= 0.5)
    assert frac == pytest.approx(1 / 8, abs=0.01)


@settings(max_examples=40, deadline=None)
@given(seed=seeds, dim=st.integers(1, 4), half=pos)
def test_vertex_switching_returns_vertices(seed, dim, half):
    g = VertexSwitching.from_box(-half * np.ones(dim), half * np.ones(dim))
    assert g.vertices.shape == (2**dim, dim)
    s = g.sequence(40, seed)
    np.testing.assert_allclose(np.abs(s), half)
    assert np.all(g.contains(s))


@settings(max_examples=40, deadline=None)
@given(seed=seeds, dim=dims, half=pos, rate=st.floats(0.0, 3.0))
def test_drift_respects_rate_and_box(seed, dim, half, rate):
    g = DriftingParameter(-half * np.ones(dim), half * np.ones(dim), rate)
    s = g.sequence(60, seed)
    assert np.all(g.contains(s, 0.0))
    assert np.all(np.linalg.norm(np.diff(s, axis=0), axis=1) <= rate + 1e-12)
    assert g.rate_ok(s)


def test_drift_initial_value_is_used():
    g = DriftingParameter([-1, -1], [1, 1], 0.01, initial=[0.5, 0.5])
    np.testing.assert_array_equal(g.sequence(3, 0)[0], [0.5, 0.5])
    with pytest.raises(ValueError, match="initial"):
        DriftingParameter([-1], [1], 0.1, initial=[2.0])


@pytest.mark.parametrize(
    "gen",
    [
        UniformBox([-1, -2], [1, 2]),
        UniformBall(0.3, 4),
        VertexSwitching(np.array([[0.0, 1.0], [1.0, 0.0], [-1.0, -1.0]])),
        DriftingParameter([-1], [1], 0.05),
        ZeroSequence(2),
    ],
)
def test_same_seed_same_sequence(gen):
    np.testing.assert_array_equal(gen.sequence(30, 7), gen.sequence(30, 7))
    np.testing.assert_array_equal(
        gen.sequence(30, np.random.default_rng(7)), gen.sequence(30, 7)
    )
    if not isinstance(gen, ZeroSequence):
        assert not np.array_equal(gen.sequence(30, 7), gen.sequence(30, 8))


def test_zero_sequence():
    assert np.all(ZeroSequence(3).sequence(5, 0) == 0)


def test_user_sequence_is_validated_against_bound():
    ball = UniformBall(1.0, 2)
    seq = UserSequence(np.array([[0.5, 0.0], [0.0, -0.9]]), bound=ball)
    np.testing.assert_array_equal(seq.sequence(2), seq.values)
    np.testing.assert_array_equal(seq.sample(1), [0.0, -0.9])
    with pytest.raises(ValueError, match=r"values\[1\]"):
        UserSequence(np.array([[0.5, 0.0], [1.0, 1.0]]), bound=ball)
    with pytest.raises(ValueError, match="requested"):
        seq.sequence(3)
    with pytest.raises(ValueError, match="non-finite"):
        UserSequence(np.array([[np.inf]]))


def test_constructor_validation():
    with pytest.raises(ValueError, match="lower"):
        UniformBox([1.0], [0.0])
    with pytest.raises(ValueError, match="equal shape"):
        UniformBox([0.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="radius"):
        UniformBall(-1.0, 2)
    with pytest.raises(ValueError, match="dim"):
        UniformBall(1.0, 0)
    with pytest.raises(ValueError, match="center"):
        UniformBall(1.0, 2, center=[0.0])
    with pytest.raises(ValueError, match="rate"):
        DriftingParameter([0.0], [1.0], -0.1)
    with pytest.raises(ValueError, match="vertices"):
        VertexSwitching(np.zeros(3))
    with pytest.raises(ValueError, match="steps"):
        UniformBox([0.0], [1.0]).sequence(-1, 0)
    with pytest.raises(TypeError, match="rng"):
        as_rng("seed")
    with pytest.raises(ValueError, match="dim"):
        UniformBox.symmetric(1.0)
    np.testing.assert_array_equal(UniformBox.symmetric(2.0, 2).lower, [-2.0, -2.0])
