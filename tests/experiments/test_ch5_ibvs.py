"""Experiments ``ch5-ibvs`` and ``ch5-ibvs-vision`` (Sec. 5.4.1): guarantees and reports."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ampc.experiments import ch5_ibvs
from ampc.experiments.registry import RunSpec, get
from ampc.experiments.results import write_run

XMAX = np.array(ch5_ibvs.ibvs_study().x_max)
UMAX = np.array(ch5_ibvs.ibvs_study().u_max)


@pytest.fixture(scope="module")
def quick_output():
    return get("ch5-ibvs").run(RunSpec(seed=0, quick=True))


def _check_loop(out, pos_tol: float, yaw_tol: float) -> None:
    m = out.metrics["RNMPC"]
    a = out.audit["RNMPC"]
    res = out.results["RNMPC"]
    assert a["constraint_violations"] == 0 and a["true_state_violations"] == 0
    # no failed solve; the only declared fallback allowed is the wall-time guard at delta
    # (an audited event that only a machine loaded ~20x beyond a solve's CPU time fires)
    assert a["solver_failures"] == a["deadline_missed_steps"] and a["fov_violations"] == 0
    assert np.all(np.abs(res.input) <= UMAX + 1e-9)
    assert np.all(np.abs(out.extra["true_x"]) <= XMAX + 1e-6)  # true state, every sample
    assert m["min_pixel_margin"] > 0  # every target point inside the image, every 0.1 delta
    assert m["final_position_error"] <= pos_tol
    assert m["final_yaw_error"] <= yaw_tol
    cl = out.details["closed_loop"]
    assert np.isfinite(m["steps_to_terminal_region"])
    assert cl["fraction_in_terminal_region_after_entry"] == 1.0  # enters and stays
    assert m["terminal_region_exits"] == 0  # the declared claim, same property
    # softened steps are counted decisions of the NMPC phase, never failures
    assert 0 <= m["softened_steps"] <= cl["nmpc_steps"] == m["steps_to_terminal_region"]


def test_quick_run_guarantees(quick_output):
    out = quick_output
    assert set(out.metrics["RNMPC"]) == set(ch5_ibvs.METRICS)
    _check_loop(out, 0.05, 0.02)
    np.testing.assert_allclose(np.round(out.metrics["RNMPC"]["s0"], 3), [0.881, 0.764, 3, 0.174])
    assert out.metrics["RNMPC"]["a_star"] == pytest.approx(3.2144e-6)
    # the exact penalty is zero whenever the hard problem is solved: some NMPC steps had a
    # positive soft slack but a feasible hard problem, and were applied unsoftened
    infos = [i for i in out.results["RNMPC"].infos if i.extra.get("mode") == "nmpc"]
    rescued = [i for i in infos if i.extra["hard_tried"] and not i.slack_active]
    assert rescued and all(i.extra["sigma"] == 0.0 for i in rescued)
    assert sum(i.slack_active for i in infos) == out.metrics["RNMPC"]["softened_steps"]


def test_design_report_checks_the_premises(quick_output):
    d = quick_output.details["design"]
    assert not d["remark_5_1"]["printed_form_has_pd_solution"]
    assert d["remark_5_1"]["printed_form_max_eigenvalue"] < 0
    assert d["assumption_5_2"]["epsilon_input"] >= 1.4702
    assert d["assumption_5_2"]["max_lf_dot_plus_l_on_Omega"] <= 0
    assert not d["terminal_region_reachable_within_T"]["reachable"]  # P infeasible at t = 0
    assert d["lipschitz"]["P_norm_over_XxU"] > d["lipschitz"]["printed"]
    cond = quick_output.details["conditions"]
    assert set(cond) == {"5.12a", "5.12b", "5.12c", "5.15"}
    for c in cond.values():
        assert c["margin"] == pytest.approx(c["rhs"] - c["lhs"])


def test_run_folder_and_figures(quick_output, tmp_path):
    folder = write_run(get("ch5-ibvs"), RunSpec(seed=0, quick=True), quick_output, tmp_path)
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["metrics"]["RNMPC"]["softened_steps"] >= 0
    details = json.loads((folder / "details.json").read_text())
    assert "conditions" in details and "5.12c" in details["conditions"]
    # the acceptance names a top-level "conditions" key of summary.json, both sides each
    assert set(summary["conditions"]) >= {"5.12a", "5.12b", "5.12c", "5.15"}
    for c in summary["conditions"].values():
        assert {"lhs", "rhs", "margin"} <= set(c)
    for name in summary["figures"]:
        assert (folder / name).stat().st_size > 1000
    assert len(summary["figures"]) == 3


def test_unknown_parameter_refused():
    with pytest.raises(ValueError, match="unknown parameter"):
        get("ch5-ibvs").run(RunSpec(quick=True, parameters={"horizon": 1}))


def test_printed_pose_gives_the_other_s0():
    st = ch5_ibvs._study_from({"printed_pose": True})
    s0 = st.moments_at(np.array(st.initial_position), st.initial_yaw)
    np.testing.assert_allclose(s0, [-1.087, 0.422, 3.0, 0.17], atol=1e-3)


def test_vision_loop_on_rendered_images():
    out = get("ch5-ibvs-vision").run(RunSpec(seed=3, quick=True))
    _check_loop(out, 0.1, 0.05)
    m = out.metrics["RNMPC"]
    assert m["lost_target_events"] == 0
    assert 0 < m["feature_error_median_px"] <= m["feature_error_max_px"] < 3.0


def test_vision_occlusion_is_declared_and_audited():
    out = get("ch5-ibvs-vision").run(
        RunSpec(
            seed=1, parameters={"duration": 2.0, "occlusion_start": 0.55, "occlusion_end": 0.85}
        )
    )
    events = out.details["vision"]["lost_target_events"]
    assert [round(t, 1) for t, _ in events] == [0.6, 0.7, 0.8]
    assert all(r.startswith("occluded") for _, r in events)
    assert out.audit["RNMPC"]["lost_target_events"] == 3
    assert out.audit["RNMPC"]["true_state_violations"] == 0


def _campaign_parameters() -> list[dict]:
    """The 20 campaign settings: seeded initial poses, random or constant disturbances."""
    e = get("ch5-ibvs")
    rng = np.random.default_rng(2021)
    return [
        {
            **e.sample_parameters(rng),
            "duration": 4.0,
            "disturbance": "constant" if seed % 4 == 3 else "random",
        }
        for seed in range(20)
    ]


@pytest.mark.parametrize("seeds", [
    (0, 3),  # one random and one constant disturbance
    pytest.param(tuple(s for s in range(20) if s not in (0, 3)), marks=pytest.mark.slow),
])
def test_campaign_of_20_seeded_disturbances_and_initial_poses(seeds):
    """20 seeds (two in the fast tier, the other 18 in the slow one): disturbance sequences
    and initial poses; zero constraint violations and every target point inside the *real*
    image at every plant step.

    Reduced in length (4 s: the NMPC phase, where the velocity and visibility bounds are
    active); the full-length runs are ``ampc campaign ch5-ibvs``. The thesis's constraints
    (X, U, on the true state at every sample) hold in every run, and the real-image
    field-of-view constraint (our addition) keeps the target in the real image, which the
    virtual-image box alone did not (seed 5, see the next test).
    """
    e = get("ch5-ibvs")
    settings = _campaign_parameters()
    for seed in seeds:
        params = settings[seed]
        out = e.run(RunSpec(seed=seed, parameters=params))
        a = out.audit["RNMPC"]
        assert a["constraint_violations"] == 0, (seed, params)
        assert a["true_state_violations"] == 0, (seed, params)
        assert a["solver_failures"] == a["deadline_missed_steps"], (seed, params)
        assert a["fov_violations"] == 0, (seed, params)
        assert out.metrics["RNMPC"]["min_pixel_margin"] > 0, (seed, params)
        # the camera stayed within the attitude margin the constraint allows for
        cl = out.details["closed_loop"]
        assert cl["max_attitude_deviation"] <= cl["attitude_margin"], (seed, params)


def test_virtual_image_box_alone_lets_the_target_leave_the_real_image():
    """Campaign seed 5 (s2(0) = 0.936 at depth 2.6 m): with only |s| <= s_max (5.9d) the
    roll that translates the quadrotor toward the target pushes it out of the real image;
    with the real-image constraint it stays inside. The same closed loop otherwise."""
    params = {**_campaign_parameters()[5], "duration": 1.0}
    e = get("ch5-ibvs")
    off = e.run(RunSpec(seed=5, parameters={**params, "real_image_constraint": False}))
    on = e.run(RunSpec(seed=5, parameters=params))
    assert off.audit["RNMPC"]["fov_violations"] > 0
    assert off.metrics["RNMPC"]["min_pixel_margin"] < 0
    assert on.audit["RNMPC"]["fov_violations"] == 0
    assert on.metrics["RNMPC"]["min_pixel_margin"] > 0
    # the constraint is imposed with an attitude margin the inner loop respected
    cl = on.details["closed_loop"]
    assert cl["max_attitude_deviation"] <= cl["attitude_margin"]


def test_closed_loop_is_deterministic_for_a_seed():
    """The decisions are bounded by iteration counts, not by time: the same seed gives the
    same inputs (the wall-time guard, which would depend on the load, is off here)."""
    st = ch5_ibvs.ibvs_study()
    runs = [ch5_ibvs.run_ibvs(st, duration=1.5, seed=4, deadline=None) for _ in range(2)]
    np.testing.assert_array_equal(runs[0][0].input, runs[1][0].input)
    np.testing.assert_array_equal(runs[0][0].state, runs[1][0].state)
    ctl = runs[0][2]
    assert ctl.cfg.deadline is None and ctl.cfg.hard_qp_max_iter == 10
    default, _ = ch5_ibvs.build_controller(st)
    assert default.cfg.deadline == st.delta  # the experiment's guard is the interval


def test_depth_certificate_is_sound_and_saves_hard_solves(quick_output):
    """Where the s3-reachability certificate says P is infeasible, the hard problem has no
    solution (IPOPT, 200 iterations); and it never fires at a step the hard solve rescued."""
    st = ch5_ibvs.ibvs_study()
    ctl, _ = ch5_ibvs.build_controller(st, solver="ipopt", max_iter=200, time_limit=5.0)
    res = quick_output.results["RNMPC"]
    nmpc = [(k, i) for k, i in enumerate(res.infos) if i.extra.get("mode") == "nmpc"]
    certified = [k for k, i in nmpc if i.extra["certified_infeasible"]]
    assert certified  # it does skip re-solves
    for _, i in nmpc:
        if not i.slack_active:
            assert not i.extra["certified_infeasible"]
    for k in certified[:: max(1, len(certified) // 6)]:
        x = res.state[k]
        ctl.reset(x)
        rh, _, _ = ctl.solve(x, warm=False, hard=True)
        assert not rh.ok, k


def test_depth_moment_reach_bounds_the_discrete_model():
    from ampc.models.quadrotor import depth_moment_reach

    st = ch5_ibvs.ibvs_study()
    ctl, _ = ch5_ibvs.build_controller(st, solver="ipopt")
    rng = np.random.default_rng(0)
    for _ in range(200):
        x = rng.uniform(-XMAX, XMAX)
        x0 = x.copy()
        ok = True
        for _ in range(4):
            x = np.asarray(ctl.F(x, rng.choice([-1, 1], 4) * UMAX)[0]).ravel()
            ok &= abs(x[6]) <= XMAX[6]
        if ok:  # a trajectory whose nodes respect the velocity bound
            assert abs(x[2] - x0[2]) <= depth_moment_reach(x0[6], XMAX[6], 0.1, 4, 1.0) + 1e-12


def test_parameters_are_declared_and_checked_before_any_work():
    from ampc.experiments.registry import ParameterError

    p = ch5_ibvs.IBVSVisionParameters.from_mapping({"noise_std": "2.5", "printed_pose": "1"})
    assert p.noise_std == 2.5 and p.printed_pose is True and p.duration is None
    for bad in ({"noise_std": -1}, {"kappa": 0}, {"solver": "osqp"}, {"initial_z": 1.0},
                {"occlusion_start": 2.0, "occlusion_end": 1.0}, {"duration": "abc"}):
        with pytest.raises(ParameterError, match=next(iter(bad)) if len(bad) == 1 else "occl"):
            get("ch5-ibvs-vision").run(RunSpec(quick=True, parameters=bad))
    assert get("ch5-ibvs").parameters is ch5_ibvs.IBVSParameters
    assert "noise_std" not in get("ch5-ibvs").parameter_names


def test_claims_are_declared_and_judged_by_their_bounds():
    claims = {c.metric: c for c in get("ch5-ibvs").claims}
    assert claims["final_position_error"].bound == 0.05
    assert claims["final_yaw_error"].bound == 0.02
    assert claims["terminal_region_exits"].bound == 0.0
    vision = {c.metric: c for c in get("ch5-ibvs-vision").claims}
    assert vision["final_position_error"].bound == 0.1 and vision["final_yaw_error"].bound == 0.05
    c = claims["final_position_error"]
    table = {"RNMPC": {"final_position_error": 0.01}}
    assert c.reduction(table) == 0.01
    assert c.verdict(c.reduction(table), None, quick=False) == "holds"
    assert c.verdict(0.2, None, quick=False).startswith("not reproduced")
    assert c.reduction({"RNMPC": {}}) is None


def test_visibility_constraint_lipschitz_constant_bounds_sampled_differences():
    """G of the real-image constraint: |c(x + e, u) - c(x, u)| <= G ||e||_P (sampled)."""
    st = ch5_ibvs.ibvs_study()
    ti = ch5_ibvs.ingredients(st, 0.1)
    pc = ch5_ibvs.visibility_constraint(st, ti.P)
    rng = np.random.default_rng(3)
    S = np.linalg.cholesky(ti.P).T  # ||e||_P = ||S e||
    worst = 0.0
    for _ in range(400):
        x = rng.uniform(-XMAX, XMAX)
        x[2] = rng.uniform(0.5, 4.0)  # in front of the camera
        u = rng.uniform(-UMAX, UMAX)
        e = rng.normal(size=7) * rng.uniform(1e-3, 0.3)
        d = np.abs(np.asarray(pc.fun(x + e, u)) - np.asarray(pc.fun(x, u))).max()
        worst = max(worst, d / np.linalg.norm(S @ e))
        assert d <= pc.lipschitz * np.linalg.norm(S @ e) + 1e-12
    assert worst > 0.3 * pc.lipschitz  # and G is not grossly conservative
