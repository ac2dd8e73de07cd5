"""Experiment ch4-self-triggered (Sec. 4.4, Table 4.1), quick form."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from ampc.experiments import ch4_self_triggered as ch4
from ampc.experiments.registry import ParameterError, RunSpec, get, load_all

# The module-scoped quick run is computed once: every test of this file on one worker.
pytestmark = pytest.mark.xdist_group("ch4-quick-run")


@pytest.fixture(scope="module")
def quick_output():
    """Both variants, all four controllers, 4 closed-loop steps."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ch4.run(RunSpec(seed=3, quick=True, parameters={"steps": 4}))


def test_registered_with_both_variants() -> None:
    load_all()
    exp = get("ch4-self-triggered")
    assert set(exp.controllers) == set(ch4.CONTROLLERS) | {
        f"{c}/as_printed" for c in ch4.CONTROLLERS}
    for m in ("J_p", "H_s", "N_s", "T_delta", "T_total", "H_s_ci95", "J_p_ci95",
              "softened_steps"):
        assert m in exp.metrics


def test_repaired_variant_keeps_every_guarantee(quick_output) -> None:
    a = quick_output.details["assumptions"]
    assert a["repaired"]["holds"] and a["repaired"]["x0_in_XN"]
    assert a["repaired"]["terminal_invariance_margin"] > 0
    assert not a["as_printed"]["holds"] and a["as_printed"]["terminal_invariance_margin"] < 0
    for c in ch4.CONTROLLERS:
        audit = quick_output.audit[c]
        # every plant step, also between triggers, and the true v in every set
        assert audit["constraint_violations"] == 0
        assert audit["solver_failures"] == 0
        # the robust ones have no estimator: not checked (None)
        assert audit["estimator_excluded_truth"] == (0 if "AMPC" in c else None)
        assert audit["slack_steps"] == 0
        # Assumption 4.1 holds by construction: v in V, d in D, the rate bound; checked
        for variant in (c, c + "/as_printed"):
            counts = quick_output.audit[variant]
            assert counts["parameter_outside_prior"] == 0
            assert counts["disturbance_outside_set"] == 0
            assert counts["parameter_rate_exceeded"] == 0
        res = quick_output.results[c]
        assert np.all(np.abs(res.state) <= 5.0 + 1e-6)
        assert np.all(np.abs(res.input) <= 1.5 + 1e-6)
        # the guarantee is claimed here (checks computed to hold), not for as_printed
        assert audit["assumptions_hold"] == 1
        assert quick_output.audit[c + "/as_printed"]["assumptions_hold"] == 0
    for c in ("ST-AMPC", "ST-RMPC"):
        assert quick_output.metrics[c]["H_s"] > 1.0
    for c in ("P-AMPC", "P-RMPC"):
        assert quick_output.metrics[c]["H_s"] == 1.0


def test_metrics_are_consistent(quick_output) -> None:
    for c, met in quick_output.metrics.items():
        res = quick_output.results[c]
        assert met["N_s"] == res.sampled.sum()
        assert met["T_delta"] == pytest.approx(met["T_total"] / met["N_s"])
        assert met["H_s"] == pytest.approx(res.steps / met["N_s"])


def test_unknown_parameter_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown parameter"):
        ch4.run(RunSpec(quick=True, parameters={"horizon": 3}))


@pytest.mark.parametrize(
    ("parameters", "message"),
    [
        ({"repeats": 0}, "parameter repeats: expected an integer >= 1"),
        ({"steps": 2.5}, "parameter steps: expected an integer >= 1"),
        ({"variants": "foo"}, "parameter variants: expected one of both, repaired, as_printed"),
        ({"screen_margin": -0.1}, "parameter screen_margin"),
    ],
)
def test_bad_values_are_refused_before_any_work(parameters, message) -> None:
    with pytest.raises(ParameterError, match=message):
        ch4.run(RunSpec(quick=True, parameters=parameters))


def test_declared_parameters_keep_the_defaults() -> None:
    assert ch4.Ch4Parameters().resolved(quick=False) == ch4.DEFAULTS
    assert ch4.Ch4Parameters().resolved(quick=True) == ch4.QUICK
    assert ch4.Ch4Parameters.from_mapping({"steps": "7"}).resolved(quick=True)["steps"] == 7


def test_claim_is_the_higher_sampling_interval_of_table_4_1() -> None:
    (claim,) = get("ch4-self-triggered").claims
    assert (claim.metric, claim.better, claim.baseline) == ("H_s", "ST-AMPC", "ST-RMPC")
    # a negative reduction of H_s: ST-AMPC samples less often (4.6 vs 4.09 steps per solve)
    assert claim.reduction(ch4.THESIS_TABLE) == pytest.approx(1 - 4.6 / 4.09)


def test_parallel_repeats_give_the_serial_results(capsys: pytest.CaptureFixture) -> None:
    """workers only changes where the seeded repeats run, not their results; their
    progress is one bar of finished closed loops."""
    jobs = [("repaired", "ST-AMPC", 0, 3, 5, False), ("repaired", "P-RMPC", 1, 3, 5, False)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        serial = ch4._run_all(jobs, workers=1)
        parallel = ch4._run_all(jobs, workers=2, progress=True, label="repaired")
    assert "repaired closed loops" in capsys.readouterr().err
    for a, b in zip(serial, parallel, strict=True):
        timing = {"T_total", "T_delta", "wall_s"}
        assert {k: v for k, v in a["values"].items() if k not in timing} == {
            k: v for k, v in b["values"].items() if k not in timing}
        assert a["audit"] == b["audit"]
    np.testing.assert_array_equal(serial[0]["result"].input, parallel[0]["result"].input)
    np.testing.assert_array_equal(serial[0]["result"].sampled, parallel[0]["result"].sampled)


def test_screened_repeats_give_the_same_results_with_one_worker_or_two() -> None:
    """The screened protocol (screen_margin) in the study's repeats: the same inputs and
    triggering instants serially and in two worker processes."""
    jobs = [("repaired", "ST-AMPC", 0, 3, 5, False, 0.05),
            ("repaired", "ST-RMPC", 1, 3, 5, False, 0.05)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        serial = ch4._run_all(jobs, workers=1)
        parallel = ch4._run_all(jobs, workers=2)
    for a, b in zip(serial, parallel, strict=True):
        timing = {"T_total", "T_delta", "wall_s"}
        assert {k: v for k, v in a["values"].items() if k not in timing} == {
            k: v for k, v in b["values"].items() if k not in timing}
    np.testing.assert_array_equal(serial[0]["result"].input, parallel[0]["result"].input)
    np.testing.assert_array_equal(serial[0]["result"].sampled, parallel[0]["result"].sampled)


def test_paired_claim_uses_the_per_seed_differences() -> None:
    """Repeat r of both controllers runs on the same seed: the claim's paired interval is
    that of the differences, which can exclude zero while the two means' intervals
    overlap (and is not significant when the differences change sign)."""
    rng = np.random.default_rng(0)
    base = rng.uniform(1.0, 1.3, 8)  # seed-to-seed spread, shared by both controllers
    per = {"ST-AMPC": {"H_s": list(base + 0.03 + rng.uniform(-0.005, 0.005, 8))},
           "ST-RMPC": {"H_s": list(base)}}
    metrics = {c: {"H_s": float(np.mean(v["H_s"])), "J_p": 800.0} for c, v in per.items()}
    out = ch4._claim(metrics, per)["repaired"]
    diff = np.array(per["ST-AMPC"]["H_s"]) - base
    assert out["H_s_paired_difference"] == pytest.approx(diff.mean())
    assert out["H_s_paired_difference_ci95"] == pytest.approx(ch4._ci95(diff))
    assert out["higher_H_s_paired"]
    # the unpaired intervals overlap: the means alone would not show it
    ci_a, ci_r = ch4._ci95(np.array(per["ST-AMPC"]["H_s"])), ch4._ci95(base)
    assert metrics["ST-AMPC"]["H_s"] - ci_a < metrics["ST-RMPC"]["H_s"] + ci_r
    per["ST-AMPC"]["H_s"] = list(base + np.where(np.arange(8) % 2, 0.03, -0.03))
    assert not ch4._claim(metrics, per)["repaired"]["higher_H_s_paired"]


def test_one_pool_runs_the_dearest_loops_first_and_returns_each_variant_its_own(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Both variants share one pool; the self-triggered loops of the repaired variant
    (N = 10) go first, the periodic ones of ``as_printed`` last, and every variant gets
    its loops back in the order of its jobs."""
    ran: list[tuple] = []
    monkeypatch.setattr(ch4, "_one_run", lambda *job: ran.append(job) or {"job": job})
    loops = ch4._run_variants(("repaired", "as_printed"), 2, 3, 5, False, 1)
    ranks = [ch4._cost_rank(job) for job in ran]
    assert ranks == sorted(ranks) and ranks[0] == 0 and ranks[-1] == 3
    assert ran[0][:2] == ("repaired", "ST-AMPC") and ran[-1][:2] == ("as_printed", "P-RMPC")
    for v in ("repaired", "as_printed"):
        assert [o["job"] for o in loops[v]] == ch4._jobs(v, 2, 3, 5, False)
