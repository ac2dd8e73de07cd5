"""The Ch.4 solve protocol is deterministic: no decision depends on wall time.

The scheduler (4.7) compares optimal values, so anything that lets the machine's load
change a solve (a CPU/wall-time cap of the solver, a time budget that decides which start
wins) changes the triggering instants.  The protocol uses iteration caps and a fixed list
of starts only; these tests run the same reduced closed loop twice, once while a
CPU-burning process competes for the cores, and require bit-identical inputs and
triggering instants.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from typing import Any

import numpy as np
import pytest

from ampc.estimation.zonotopic import ZonotopicSetMembership
from ampc.experiments.ch4_self_triggered import _controller, variant_data
from ampc.models import NonlinearPlant
from ampc.sim import simulate
from ampc.sim.uncertainty import DriftingParameter, UniformBox

STEPS = 7


def _closed_loop(name: str, variant: str = "repaired",
                 controller: Any = None) -> tuple[np.ndarray, np.ndarray]:
    data = variant_data(variant)
    ex = data["example"]
    lb, ub = ex.parameter_box("positive")
    dm = data["d_max"]
    plant = NonlinearPlant(ex.system, DriftingParameter(lb, ub, ex.delta_bar),
                           UniformBox([-dm, -dm], [dm, dm]), dt=ex.S)
    est = (ZonotopicSetMembership(ex.system, data["V"], data["D"], ex.delta_bar)
           if name == "ST-AMPC" else None)
    ctrl = _controller(name, data) if controller is None else controller
    res = simulate(plant, ctrl, ex.x0, STEPS, estimator=est, seed=3)
    return res.input.copy(), np.flatnonzero(res.sampled)


def _busy_process() -> subprocess.Popen:
    """One process spinning on a core for the duration of a test."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def test_solver_options_carry_no_time_limit() -> None:
    """IPOPT's time caps stay at their (unreachable) defaults; the iteration cap decides."""
    data = variant_data("repaired")
    ctrl = _controller("ST-AMPC", data)
    opts = ctrl.nlp.solver_options
    assert not any("time" in key for key in opts), opts
    assert opts["ipopt.max_iter"] > 0


def test_same_closed_loop_twice_is_bit_identical_also_under_load() -> None:
    """ST-AMPC: the estimator's LPs and every solve of (4.7) in the loop."""
    name = "ST-AMPC"
    u1, t1 = _closed_loop(name)
    busy = _busy_process()
    try:
        u2, t2 = _closed_loop(name)
    finally:
        busy.kill()
        busy.wait()
    assert t1.size >= 2  # the loop triggered more than once
    np.testing.assert_array_equal(t1, t2)
    assert u1.tobytes() == u2.tobytes()


def test_a_reused_controller_repeats_the_loop_of_a_new_one() -> None:
    """The Ch.4 study reuses one controller per worker process for its repeats: after
    ``simulate`` resets it, a second loop is bit-identical to the first (the NLPs keep
    no state between solves, and the skipped x0 ∈ X_N check cannot change a decision)."""
    data = variant_data("repaired")
    ctrl = _controller("ST-AMPC", data)
    u1, t1 = _closed_loop("ST-AMPC", controller=ctrl)
    u2, t2 = _closed_loop("ST-AMPC", controller=ctrl)
    np.testing.assert_array_equal(t1, t2)
    assert u1.tobytes() == u2.tobytes()


@pytest.mark.slow  # fast twin: the screened repeats with one worker or two (test_ch4_...)
def test_screened_protocol_is_bit_identical_also_under_load() -> None:
    """The screened protocol (MinMaxConfig.screen_margin) decides by values and counts
    only: the same loop twice, once beside a CPU-burning process, is bit-identical."""
    data = variant_data("repaired")

    def screened() -> Any:
        ctrl = _controller("ST-AMPC", data)
        ctrl.config = dataclasses.replace(ctrl.config, screen_margin=0.05)
        return ctrl

    u1, t1 = _closed_loop("ST-AMPC", controller=screened())
    busy = _busy_process()
    try:
        u2, t2 = _closed_loop("ST-AMPC", controller=screened())
    finally:
        busy.kill()
        busy.wait()
    assert t1.size >= 2
    np.testing.assert_array_equal(t1, t2)
    assert u1.tobytes() == u2.tobytes()
