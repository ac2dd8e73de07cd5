"""Work and memory are bounded before they are spent: hostile or mistaken inputs are
refused within seconds with one line and exit 2, leaving nothing behind."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from ampc._problem_size import (
    DEFAULT_MAX_PROBLEM_MEMORY,
    MAX_PROBLEM_MEMORY_ENV,
    check_problem_size,
    max_problem_memory,
    sdp_size,
)
from ampc.errors import ProblemTooLargeError
from ampc.experiments.config import MAX_DEPTH, ConfigError, load_config, validate_config

TOY = Path(__file__).resolve().parents[1] / "data" / "config_toy.yaml"


def ampc(*args: str, env: dict[str, str] | None = None, timeout: float = 120):
    return subprocess.run([sys.executable, "-m", "ampc", *args], capture_output=True,
                          text=True, timeout=timeout, env=env)


def refused(out: subprocess.CompletedProcess[str], message: str) -> str:
    """Exit 2, one line ``ampc: error: ...`` containing ``message``, no traceback."""
    assert out.returncode == 2, (out.returncode, out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert "Traceback" not in out.stderr
    assert len(lines) == 1 and lines[0].startswith("ampc: error: "), lines
    assert message in lines[0], lines
    return lines[0]


def toy() -> dict:
    return yaml.safe_load(TOY.read_text())


def tube_toy() -> dict:
    doc = toy()
    doc["controllers"] = [{"type": "elastic_tube", "label": "RMPC1"}]
    return doc


# --------------------------------------------------------------------- problem size


def test_the_sdp_estimate_is_the_allocation_clarabel_makes() -> None:
    # ch3-linear with N = 1000: W is 1002 x 1002; CLARABEL aborted the process with
    # "memory allocation of 2020074120072 bytes failed", its dense block of one cone.
    size = sdp_size("W", [1002], 1002 * 1003 // 2)
    assert size.memory == 2020074120072
    with pytest.raises(ProblemTooLargeError, match=r"W is too large: .*above the limit of "
                       r"2\.0 GiB .*AMPC_MAX_PROBLEM_MEMORY"):
        check_problem_size(size)
    assert check_problem_size(sdp_size("small", [12] * 5, 78)).memory < 10**6


def test_the_memory_limit_is_raised_by_its_environment_variable(monkeypatch) -> None:
    assert max_problem_memory() == DEFAULT_MAX_PROBLEM_MEMORY
    monkeypatch.setenv(MAX_PROBLEM_MEMORY_ENV, "3T")
    assert max_problem_memory() == 3 * 1024**4
    check_problem_size(sdp_size("W", [1002], 1))  # 1.8 TiB < 3 TiB: accepted
    monkeypatch.setenv(MAX_PROBLEM_MEMORY_ENV, "lots")
    with pytest.raises(ValueError, match="AMPC_MAX_PROBLEM_MEMORY: expected a size"):
        max_problem_memory()


def test_a_tube_problem_too_large_is_refused_before_it_is_built() -> None:
    from ampc.control import TubeMPCProblem
    from ampc.models import ch3_linear_example
    from ampc.sets import Ellipsoid

    ex = ch3_linear_example()
    F, G = ex.mixed_constraints
    Theta0 = Ellipsoid.ball(ex.theta_center, ex.theta_radius)
    t0 = time.perf_counter()
    with pytest.raises(ProblemTooLargeError, match=r"Lemma 3\.2 LMI .*N = 1000"):
        TubeMPCProblem(ex.system, F=F, G=G, theta_set=Theta0, Q=ex.Q, R=ex.R, N=1000)
    assert time.perf_counter() - t0 < 5


def test_run_with_a_huge_horizon_is_one_line_and_exit_2_not_sigabrt(tmp_path: Path) -> None:
    out_dir = tmp_path / "results"
    out = ampc("run", "ch3-linear", "--quick", "--set", "N=1000", "--out", str(out_dir))
    line = refused(out, "experiment 'ch3-linear': the Lemma 3.2 LMI")
    assert "N = 1000" in line and "AMPC_MAX_PROBLEM_MEMORY" in line
    assert not out_dir.exists()  # nothing left behind


def test_a_configured_horizon_too_large_is_refused_at_validation(tmp_path: Path) -> None:
    doc = tube_toy()
    doc["horizon"] = 10000
    with pytest.raises(ConfigError, match=r"^horizon: the Lemma 3\.2 LMI .* is too large"):
        validate_config(doc)
    path = tmp_path / "big.yaml"
    path.write_text(yaml.safe_dump(doc))
    refused(ampc("run", "--config", str(path), "--out", str(tmp_path / "o")), "horizon: ")
    assert not (tmp_path / "o").exists()


def test_large_state_dimensions_are_refused_from_the_estimate() -> None:
    n = 60
    doc = tube_toy()
    doc["system"] = {"kind": "linear_parametric", "A0": (0.5 * np.eye(n)).tolist(),
                     "B0": np.ones((n, 1)).tolist(), "A": [(0.01 * np.eye(n)).tolist()]}
    doc["constraints"] = {"state": {"type": "box", "lower": [-5] * n, "upper": [5] * n},
                          "input": {"type": "box", "lower": [-2], "upper": [2]}}
    doc["initial_state"] = [0.0] * n
    doc["horizon"] = 100
    with pytest.raises(ConfigError, match=r"^horizon: .*W of size 160x160.*too large"):
        validate_config(doc)
    # n_x = 60 with the default horizon: the gain design LMI (blocks of 181 x 181) alone
    # needs more than 2 GiB (CLARABEL's dense cone blocks)
    del doc["horizon"]
    with pytest.raises(ConfigError, match=r"^system: the gain design LMI .*181x181.*too "
                       r"large"):
        validate_config(doc)
    n = 20  # a moderate size is accepted
    doc["system"] = {"kind": "linear_parametric", "A0": (0.5 * np.eye(n)).tolist(),
                     "B0": np.ones((n, 1)).tolist(), "A": [(0.01 * np.eye(n)).tolist()]}
    doc["constraints"] = {"state": {"type": "box", "lower": [-5] * n, "upper": [5] * n},
                          "input": {"type": "box", "lower": [-2], "upper": [2]}}
    doc["initial_state"] = [0.0] * n
    validate_config(doc)


# ----------------------------------------------------------------------- YAML bounds

_BOMB = "\n".join(
    [f'a: &a [{",".join(["lol"] * 9)}]']
    + [f"{k}: &{k} [{','.join([f'*{p}'] * 9)}]" for p, k in zip("abcdefgh", "bcdefghi",
                                                                strict=True)]
) + "\n"


def test_an_alias_bomb_is_refused_within_a_second(tmp_path: Path) -> None:
    path = tmp_path / "bomb.yaml"
    path.write_text(_BOMB)
    assert len(_BOMB) < 400
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=r"expands to more than 200,000 values"):
        load_config(path)
    assert time.perf_counter() - t0 < 1.0
    out = ampc("run", "--config", str(path), "--out", str(tmp_path / "o"))
    refused(out, f"config file {path} (line ")
    assert not (tmp_path / "o").exists()


def test_a_few_aliases_are_still_plain_yaml(tmp_path: Path) -> None:
    text = TOY.read_text().replace("input: {type: box, lower: [-2], upper: [2]}",
                                   "input: &u {type: box, lower: [-2], upper: [2]}")
    text += "title: with an alias\n"
    path = tmp_path / "alias.yaml"
    path.write_text(text)
    assert load_config(path).document["constraints"]["input"]["upper"] == [2]


def test_deep_nesting_is_one_line_naming_the_key(tmp_path: Path) -> None:
    depth = 100_000
    path = tmp_path / "deep.yaml"
    path.write_text("name: deep\nsystem:\n  A0: " + "[" * depth + "]" * depth + "\n")
    t0 = time.perf_counter()
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert time.perf_counter() - t0 < 5
    message = str(info.value)
    assert "system.A0[0]" in message and f"nested deeper than {MAX_DEPTH} levels" in message
    out = ampc("run", "--config", str(path), "--out", str(tmp_path / "o"))
    refused(out, "system.A0[0]")

    nested: list = []
    inner = nested
    for _ in range(depth):  # the same through the Python API: no RecursionError
        inner.append([])
        inner = inner[0]
    doc = toy()
    doc["system"]["A0"] = nested
    with pytest.raises(ConfigError, match=r"^system\.A0\[0\].*nested deeper than"):
        validate_config(doc)


# ------------------------------------------------------------------- sweeps and runs


def test_a_sweep_above_the_cap_is_refused_before_any_point_is_validated() -> None:
    doc = toy()
    doc["campaign"] = {"runs": 1, "sweep": {f"cost.{k}": list(range(20)) for k in
                                            ("a", "b", "c", "d", "e", "f")}}
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=r"campaign\.sweep: 64,000,000 points "
                       r"\(20 x 20 x 20 x 20 x 20 x 20\), above campaign\.max_sweep_points "
                       r"= 1,000"):
        validate_config(doc)
    assert time.perf_counter() - t0 < 1.0


def test_the_sweep_cap_is_raised_by_its_key() -> None:
    doc = toy()
    doc["campaign"] = {"runs": 1, "max_sweep_points": 2,
                       "sweep": {"simulation.steps": [4, 5, 6]}}
    with pytest.raises(ConfigError, match="above campaign.max_sweep_points = 2"):
        validate_config(doc)
    doc["campaign"]["max_sweep_points"] = 3
    assert len(validate_config(doc).points) == 3


def test_runs_times_points_above_max_runs_is_refused() -> None:
    doc = toy()
    doc["campaign"] = {"runs": 60_000, "sweep": {"simulation.steps": [4, 5]}}
    with pytest.raises(ConfigError, match=r"^campaign\.runs: 60,000 runs x 2 sweep points = "
                       r"120,000 runs, above campaign\.max_runs = 100,000"):
        validate_config(doc)
    doc["campaign"]["max_runs"] = 120_000
    validate_config(doc)


def test_runs_above_the_cap_are_refused_before_any_work(tmp_path: Path) -> None:
    out_dir = tmp_path / "camp"
    t0 = time.perf_counter()
    out = ampc("campaign", "nominal-linear", "--runs", "10000000", "--out", str(out_dir))
    refused(out, "--runs 10000000 is above the limit of 100,000 runs per campaign (raise "
                 "it explicitly with --max-runs)")
    assert time.perf_counter() - t0 < 30 and not out_dir.exists()


def test_runs_above_max_runs_are_refused_by_the_api(tmp_path: Path) -> None:
    from ampc.experiments.campaign import CampaignError, run_campaign

    with pytest.raises(CampaignError, match="runs = 11 is above the limit of 10 runs"):
        run_campaign("nominal-linear", 11, tmp_path / "c", max_runs=10)
    assert not (tmp_path / "c").exists()


# ----------------------------------------------------------- labels and the report


def test_a_label_the_figures_cannot_draw_is_refused_at_validation(tmp_path: Path) -> None:
    doc = toy()
    doc["controllers"][0]["label"] = r"$\frac{1}{$"
    with pytest.raises(ConfigError, match=r"^controllers\[0\]\.label: .* is not a formula "
                       r"the figures can draw"):
        validate_config(doc)
    doc["controllers"][0]["label"] = "cost $5 and $x$"  # three $: plain text
    validate_config(doc)
    doc["controllers"][0]["label"] = r"$\alpha$"  # a formula it draws
    validate_config(doc)
    doc["title"] = r"$\sqrt{$"
    with pytest.raises(ConfigError, match=r"^title: "):
        validate_config(doc)


def test_a_broken_sibling_summary_is_that_folders_and_the_run_succeeds(
    tmp_path: Path,
) -> None:
    out_dir = tmp_path / "results"
    sibling = out_dir / "other"
    sibling.mkdir(parents=True)
    broken = {"experiment": "other", "quick": True, "seed": 0, "thesis": {},
              "metrics": {"P": {"J": 1.0}}, "audit": "x", "timing": {}, "figures": []}
    (sibling / "summary.json").write_text(json.dumps(broken))
    content = (sibling / "summary.json").read_bytes()
    out = ampc("run", "--config", str(TOY), "--quick", "--out", str(out_dir),
               env={**os.environ, "MPLBACKEND": "Agg"})
    assert out.returncode == 0, (out.stdout, out.stderr)
    warning = out.stderr.strip().splitlines()
    assert len(warning) == 1 and warning[0].startswith("ampc: warning: "), warning
    assert f"{sibling / 'summary.json'} is not an ampc run summary (audit: " in warning[0]
    assert "left out of" in warning[0]
    assert (out_dir / "toy" / "summary.json").is_file()
    report = (out_dir / "report.md").read_text()
    assert "toy" in report and "other" not in report
    assert (sibling / "summary.json").read_bytes() == content  # left as it was


def test_configs_validated_before_stay_valid() -> None:
    doc = copy.deepcopy(toy())
    assert validate_config(doc).name == "toy"


def test_a_dense_qp_too_large_is_refused_before_its_backend_is_set_up(tmp_path: Path) -> None:
    import scipy.sparse as sp

    from ampc.control.ocp import ParametricQP
    from ampc.control.ocp.qp import qp_memory

    assert qp_memory("q", 30002, 80002, 0, "daqp").memory == 8 * (30002**2 + 80002 * 30002)
    n = 20000  # DAQP would hold P and A densely: 6.4 GB
    eye = sp.identity(n, format="csc")
    with pytest.raises(ProblemTooLargeError, match=r"the QP 'q' on daqp \(dense: 20000 "
                       r"variables, 20000 rows\) is too large"):
        ParametricQP(eye, np.zeros(n), eye, -np.ones(n), np.ones(n), solver="daqp", name="q")
    ParametricQP(eye, np.zeros(n), eye, -np.ones(n), np.ones(n), solver="osqp", name="q")

    doc = toy()  # the nominal MPC with horizon 10000: one line, exit 2, nothing written
    doc["horizon"] = 10000
    path = tmp_path / "long.yaml"
    path.write_text(yaml.safe_dump(doc))
    out = ampc("run", "--config", str(path), "--quick", "--out", str(tmp_path / "o"))
    refused(out, "experiment 'toy': the QP 'MPC' on daqp (dense: 30002 variables")
    assert not (tmp_path / "o").exists()
