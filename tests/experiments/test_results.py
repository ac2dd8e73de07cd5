"""Result files of a run (summary.json, trajectories.npz, figures), report.md and plots."""

from __future__ import annotations

import dataclasses
import importlib
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ampc.experiments.registry import RunSpec
from ampc.experiments.report import FAILURES_FILE, relative_difference, write_report
from ampc.experiments.results import (
    SUMMARY_KEYS,
    dumps_strict,
    load_summary,
    to_jsonable,
    write_run,
)
from ampc.plots import save_figure, state_input_figure, time_series_figure

_HERE = Path(__file__).resolve().parent
if str(_HERE) not in sys.path:
    sys.path.insert(0, str(_HERE))
toy = importlib.import_module("ampc_toy_experiments")

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _strict_loads(text: str):
    def reject(token: str):
        raise AssertionError(f"non-standard JSON constant {token}")

    return json.loads(text, parse_constant=reject)


def _write(experiment, out: Path, seed: int = 3, quick: bool = True) -> Path:
    spec = RunSpec(seed=seed, quick=quick)
    return write_run(experiment, spec, experiment.run(spec), out)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_run_folder_has_exactly_the_summary_keys_and_files(tmp_path: Path) -> None:
    folder = _write(toy.TOY_OK, tmp_path)
    assert folder == tmp_path / "toy-ok"
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        ["summary.json", "trajectories.npz", "toy_state_input.png"]
    )
    summary = _strict_loads((folder / "summary.json").read_text())
    assert list(summary) == list(SUMMARY_KEYS)
    assert summary["experiment"] == "toy-ok"
    assert summary["quick"] is True
    assert summary["seed"] == 3
    assert summary["thesis"] == {"P": {"J": 1.0}}
    assert set(summary["metrics"]["P"]) == {"J", "seed", "a"}
    assert summary["audit"] == {
        "P": {"constraint_violations": 0, "solver_failures": 0, "estimator_excluded_truth": 0,
        "slack_steps": 0, "set_growth_steps": 0, "parameter_outside_prior": None,
        "disturbance_outside_set": None, "parameter_rate_exceeded": None}
    }
    assert set(summary["timing"]["P"]) == {"median_ms", "p95_ms", "max_ms"}
    assert summary["timing"]["P"]["median_ms"] <= summary["timing"]["P"]["max_ms"]
    assert summary["figures"] == ["toy_state_input.png"]
    assert (folder / "toy_state_input.png").read_bytes().startswith(PNG_MAGIC)
    assert load_summary(folder) == summary
    # Nothing else (temporary folders) is left beside the result.
    assert [p.name for p in tmp_path.iterdir()] == ["toy-ok"]


def test_trajectories_hold_every_array_and_load_without_pickle(tmp_path: Path) -> None:
    spec = RunSpec(seed=1, quick=True)
    output = toy.TOY_OK.run(spec)
    folder = write_run(toy.TOY_OK, spec, output, tmp_path)
    with np.load(folder / "trajectories.npz", allow_pickle=False) as data:
        keys = set(data.files)
        result = output.results["P"]
        for field in ("time", "state", "input", "sampled", "solve_time", "cost"):
            assert f"P/{field}" in keys
            np.testing.assert_array_equal(data[f"P/{field}"], getattr(result, field))
        assert list(data["P/solver_status"]) == list(result.solver_status)
        assert float(data["P/dt"]) == 1.0
        # Absent optional arrays are not invented.
        assert "P/theta_hat" not in keys


def test_summary_json_is_strict_nan_and_inf_become_null(tmp_path: Path) -> None:
    folder = _write(toy.TOY_NAN, tmp_path)
    text = (folder / "summary.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    summary = _strict_loads(text)
    assert summary["metrics"]["P"]["undefined"] is None
    assert summary["metrics"]["P"]["big"] is None
    assert np.isfinite(summary["metrics"]["P"]["J"])


def test_to_jsonable_converts_numpy_and_non_finite_values() -> None:
    value = {"a": np.float64(1.5), "b": np.int32(2), "c": np.array([1.0, np.nan]),
             "d": (np.inf, True), 3: np.bool_(False)}
    assert to_jsonable(value) == {"a": 1.5, "b": 2, "c": [1.0, None], "d": [None, True],
                                  "3": False}
    assert "NaN" not in dumps_strict({"x": float("nan")})
    with pytest.raises(TypeError, match="object"):
        to_jsonable(object())


@pytest.mark.parametrize("error", [RuntimeError("figure broke"), KeyboardInterrupt()])
def test_interrupted_write_leaves_nothing_half_written(tmp_path: Path, error) -> None:
    good = _write(toy.TOY_OK, tmp_path, seed=3)
    before = _snapshot(good)

    def broken_figures(output, out_dir: Path) -> list[str]:
        # One figure is written completely, then the next one fails midway.
        state_input_figure(output.results, out_dir / "toy_state_input.png", ["x"], ["u"])
        (out_dir / "second.png").write_bytes(PNG_MAGIC[:4])
        raise error

    broken = dataclasses.replace(toy.TOY_OK, figures=broken_figures)
    with pytest.raises(type(error)):
        _write(broken, tmp_path, seed=4)
    # The earlier complete result is untouched and no temporary folder or file remains.
    assert _snapshot(good) == before
    assert [p.name for p in tmp_path.iterdir()] == ["toy-ok"]
    assert load_summary(good)["seed"] == 3


def test_a_new_complete_run_replaces_the_earlier_one(tmp_path: Path) -> None:
    _write(toy.TOY_OK, tmp_path, seed=3)
    folder = _write(toy.TOY_OK, tmp_path, seed=5, quick=False)
    summary = load_summary(folder)
    assert (summary["seed"], summary["quick"]) == (5, False)
    assert [p.name for p in tmp_path.iterdir()] == ["toy-ok"]


def test_listing_a_figure_that_was_not_written_is_an_error(tmp_path: Path) -> None:
    liar = dataclasses.replace(toy.TOY_OK, figures=lambda output, out_dir: ["missing.png"])
    with pytest.raises(RuntimeError, match="missing.png"):
        _write(liar, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_load_summary_rejects_a_file_that_is_not_a_summary(tmp_path: Path) -> None:
    path = tmp_path / "summary.json"
    path.write_text(json.dumps({"experiment": "x"}))
    with pytest.raises(ValueError, match="not an ampc run summary"):
        load_summary(tmp_path)


def test_report_compares_thesis_and_ours_with_relative_differences(tmp_path: Path) -> None:
    folder = _write(toy.TOY_OK, tmp_path)
    summary = load_summary(folder)
    report = write_report(tmp_path, [summary], failures={"broken": "ValueError: no"})
    assert report == tmp_path / "report.md"
    text = report.read_text()
    j = summary["metrics"]["P"]["J"]
    expected = f"{100 * (j - 1.0) / 1.0:+.2f} %"
    assert f"| P | J | 1 | {j:.4g} | {expected} |" in text
    # "seed" has no thesis value: a dash, not a number.
    assert "| P | seed | — |" in text
    assert "![toy-ok: toy_state_input.png](toy-ok/toy_state_input.png)" in text
    assert (tmp_path / "toy-ok/toy_state_input.png").is_file()
    assert f"{os.cpu_count()} logical CPUs" in text
    assert "constraint violations" in text and "median" in text
    assert "**broken**: ValueError: no" in text


def test_relative_difference_is_undefined_without_a_thesis_value() -> None:
    assert relative_difference(9.0, 10.0) == pytest.approx(-0.1)
    assert relative_difference(11.0, -10.0) == pytest.approx(2.1)
    assert relative_difference(1.0, None) is None
    assert relative_difference(1.0, 0.0) is None
    assert relative_difference(None, 1.0) is None


def test_plots_write_png_files_atomically(tmp_path: Path) -> None:
    t = np.arange(5.0)
    path = time_series_figure({"a": (t, t**2)}, tmp_path / "ts.png", "y", hlines={"b": 2})
    assert path.read_bytes().startswith(PNG_MAGIC)
    with pytest.raises(ValueError, match="shape"):
        time_series_figure({"a": (t, t[:3])}, tmp_path / "bad.png", "y")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ts.png"]

    from matplotlib.figure import Figure

    fig = Figure()
    fig.subplots().plot([0, 1], [1, 0])
    assert save_figure(fig, tmp_path / "f.png").read_bytes().startswith(PNG_MAGIC)
    with pytest.raises(ValueError, match="labels"):
        state_input_figure({"P": toy.toy_result(0, 3)}, tmp_path / "x.png", ["x", "y"], ["u"])


def test_details_are_written_beside_the_summary_and_shown_in_the_report(tmp_path: Path) -> None:
    spec = RunSpec(seed=1, quick=True)
    output = dataclasses.replace(
        toy.TOY_OK.run(spec),
        details={"design": {"margin_6_20a": -3.83, "holds": False}, "note": "checked"},
    )
    folder = write_run(toy.TOY_OK, spec, output, tmp_path)
    details = _strict_loads((folder / "details.json").read_text())
    assert details == {"design": {"margin_6_20a": -3.83, "holds": False}, "note": "checked"}
    assert list(load_summary(folder)) == list(SUMMARY_KEYS)  # the summary keys stay exact
    report = write_report(tmp_path, [load_summary(folder)]).read_text()
    assert "margin_6_20a: -3.83" in report and "holds: false" in report


def _ch6_like_summary(quick: bool, audit: dict | None = None) -> dict:
    """A ch6-agv summary with made-up numbers of ours (the report's logic, not the study)."""
    from ampc.experiments import ch6_agv

    return {
        "experiment": "ch6-agv", "quick": quick, "seed": 0, "thesis": ch6_agv.THESIS,
        "metrics": {"ALMPC": {"J_p": 0.0839, "MSE_x": 0.00048, "MSE_u": 0.00055,
                              "V_bar": 0.392},
                    "RMPC": {"J_p": 0.1496, "MSE_x": 0.00271, "MSE_u": 0.00061,
                             "V_bar": 1.738}},
        "audit": audit or {"ALMPC": {"constraint_violations": 0, "solver_failures": 0}},
        "timing": {}, "figures": [],
    }


def test_report_leads_with_the_claim_ours_in_the_same_form_and_the_verdict(
    tmp_path: Path,
) -> None:
    text = write_report(tmp_path, [_ch6_like_summary(quick=False)]).read_text()
    section = text[text.index("## ch6-agv"):]
    thesis = section.index("- **Thesis (Table 6.1):** ALMPC 32 % less J_p than RMPC.")
    ours = section.index("- **Ours:** ALMPC 44 % less J_p than RMPC.")  # 1 - 0.0839/0.1496
    verdict = section.index("- **Verdict:** holds (our advantage is at least the printed one).")
    table = section.index("| Controller | Metric | Thesis | Ours |")
    assert thesis < ours < verdict < table
    assert "ALMPC 82 % less MSE_x than RMPC" in section
    # Every difference above 10 % carries the reason and a link to docs/reproduction.md.
    j_row = next(line for line in section.splitlines() if line.startswith("| ALMPC | J_p |"))
    assert "3-9x below the printed ones" in j_row
    assert "reproduction.md#chapter-6-section-65-experiment-ch6-agv)" in j_row
    assert "Quick run" not in section


def test_a_quick_run_is_marked_not_comparable_and_an_unclean_audit_is_flagged(
    tmp_path: Path,
) -> None:
    audit = {"RMPC": {"constraint_violations": None, "solver_failures": 2}}
    text = write_report(tmp_path, [_ch6_like_summary(quick=True, audit=audit)]).read_text()
    assert "**Quick run: not comparable to the printed table.**" in text
    assert "- **Verdict:** not comparable (quick run" in text
    j_row = next(line for line in text.splitlines() if line.startswith("| ALMPC | J_p |"))
    assert j_row.endswith("| quick run: not comparable |")
    assert "**Guarantee audit not clean:** RMPC: 2 solver failures." in text
    assert "| RMPC | not checked | 2 |" in text  # None is "not checked", not 0


def test_summary_keeps_every_audit_count_and_none_for_not_checked(tmp_path: Path) -> None:
    from ampc.experiments.registry import ExperimentOutput
    from ampc.experiments.results import audit_counts, audit_problems
    from ampc.sim.result import Audit

    result = dataclasses.replace(
        toy.toy_result(0, 4),
        audit=Audit(constraint_violations=None, slack_steps=np.int64(2), set_growth_steps=1),
    )
    output = ExperimentOutput(results={"P": result}, metrics={"P": {}},
                              audit={"P": {"extra_count": np.int32(4)}})
    counts = audit_counts(output)["P"]
    assert counts == {"constraint_violations": None, "solver_failures": 0,
                      "estimator_excluded_truth": 0, "slack_steps": 2, "set_growth_steps": 1,
                      "parameter_outside_prior": None, "disturbance_outside_set": None,
                      "parameter_rate_exceeded": None, "extra_count": 4}
    assert all(type(v) is int for v in counts.values() if v is not None)
    assert audit_problems({"P": counts}) == ["P: 1 set growth steps"]  # slack is not a problem


def test_a_controller_whose_assumptions_fail_is_listed_apart_not_hidden() -> None:
    from ampc.experiments.results import ASSUMPTIONS_HOLD, audit_problems

    audit = {"A": {"constraint_violations": 1, ASSUMPTIONS_HOLD: 1},
             "B": {"constraint_violations": 2, ASSUMPTIONS_HOLD: 0},
             "C": {"solver_failures": 3}}
    assert audit_problems(audit) == ["A: 1 constraint violations", "C: 3 solver failures"]
    assert audit_problems(audit, without_guarantee=True) == ["B: 2 constraint violations"]


def test_a_rebuilt_report_keeps_the_failures_until_the_experiment_runs(tmp_path: Path) -> None:
    """``ampc reproduce`` records its failed experiments beside the report; a report
    rebuilt after another run (``failures=None``, as ``ampc run --config`` does) still
    lists them, until the failed experiment itself has written a newer summary."""
    folder = _write(toy.TOY_OK, tmp_path)
    write_report(tmp_path, [load_summary(folder)], failures={"broken": "ValueError: no"})
    assert json.loads((tmp_path / FAILURES_FILE).read_text()) == {"broken": "ValueError: no"}
    text = write_report(tmp_path, [load_summary(folder)]).read_text()
    assert "**broken**: ValueError: no" in text
    (tmp_path / "broken").mkdir()
    time.sleep(0.01)
    (tmp_path / "broken" / "summary.json").write_text("{}")
    text = write_report(tmp_path, [load_summary(folder)]).read_text()
    assert "broken" not in text
    assert json.loads((tmp_path / FAILURES_FILE).read_text()) == {}
    # a clean reproduce clears the record
    write_report(tmp_path, [load_summary(folder)], failures={"x": "boom"})
    write_report(tmp_path, [load_summary(folder)], failures={})
    assert "boom" not in write_report(tmp_path, [load_summary(folder)]).read_text()


def test_user_labels_are_drawn_as_plain_text(tmp_path: Path) -> None:
    """A label matplotlib would parse as mathtext (an unclosed $...$) or hide (a leading
    underscore) is drawn as written, not an error after the simulation."""
    from ampc.plots import plain_text

    results = {"$\\frac{1}{$": toy.toy_result(0, 3), "_hidden": toy.toy_result(1, 3)}
    path = state_input_figure(results, tmp_path / "labels.png", ["x"], ["u"],
                              title="cost $J_p$ of $\\frac{")
    assert path.is_file() and path.stat().st_size > 0
    assert plain_text("a $b$") == "a \\$b\\$" and not plain_text("_x").startswith("_")
