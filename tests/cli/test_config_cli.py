"""``ampc run --config``, ``ampc campaign --config`` and ``ampc config-schema`` as a user
calls them (subprocesses): output, files and exit codes 0, 1, 2, 3 and 4."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jsonschema
import yaml

from ampc.experiments.campaign import read_runs
from ampc.experiments.results import load_summary

SRC = Path(__file__).resolve().parents[2] / "src"

#: The shared small configuration, with an invariant terminal set for the nominal MPC.
SMALL = yaml.safe_load((Path(__file__).resolve().parents[1] / "data" / "config_toy.yaml")
                       .read_text(encoding="utf-8"))
SMALL["name"] = "small-loop"
SMALL["controllers"] = [{"type": "nominal", "label": "MPC", "terminal_set": "maximal_invariant"}]


def _ampc(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    return subprocess.run([sys.executable, "-m", "ampc", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


def _file(tmp_path: Path, doc: dict, name: str = "c.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return path


def test_run_config_clean_exit_0(tmp_path):
    path = _file(tmp_path, SMALL)
    done = _ampc("run", "--config", str(path), "--quick", "--out", "res", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "small-loop: wrote" in done.stdout and "MPC: constraint_violations=0" in done.stdout
    summary = load_summary(tmp_path / "res" / "small-loop")
    assert summary["experiment"] == "small-loop" and summary["seed"] == 0
    assert summary["metrics"]["MPC"]["solves"] == 3
    assert (tmp_path / "res" / "report.md").is_file()


def test_run_config_unclean_audit_exit_3(tmp_path):
    """A nominal MPC on the wrong model near the constraint boundary breaks it."""
    doc = json.loads(json.dumps(SMALL))
    doc["name"] = "wrong-model"
    doc["system"]["A"] = [[[0.0, 0.0], [0.5, 0.0]]]
    doc["constraints"] = {"state": {"type": "box", "lower": [-1, -1], "upper": [1, 1]},
                          "input": {"type": "box", "lower": [-0.5], "upper": [0.5]}}
    doc["uncertainty"]["true_parameter"] = [1.0]
    doc["initial_state"] = [0.95, 0.9]
    doc["controllers"] = [{"type": "nominal", "label": "MPC", "theta": [-1.0]}]
    done = _ampc("run", "--config", str(_file(tmp_path, doc)), "--quick", "--out", "res",
                 cwd=tmp_path)
    assert done.returncode == 3, done.stderr
    assert "audit not clean (wrong-model)" in done.stderr
    summary = load_summary(tmp_path / "res" / "wrong-model")
    assert summary["audit"]["MPC"]["constraint_violations"] > 0


def _premise_case(tmp_path: Path, name: str, plant: dict) -> tuple:
    doc = json.loads(json.dumps(SMALL))
    doc["name"] = name
    doc["uncertainty"]["disturbance"] = {"type": "box", "lower": [-0.001, -0.001],
                                         "upper": [0.001, 0.001]}
    doc["plant"] = plant
    done = _ampc("run", "--config", str(_file(tmp_path, doc)), "--quick", "--out", "res",
                 cwd=tmp_path)
    return done, load_summary(tmp_path / "res" / name)


def test_run_config_true_parameter_outside_the_prior_exit_4_without_a_guarantee(tmp_path):
    """The plant's theta* = 1.5 outside Theta_0 = [-1, 1]: the run finishes and is written,
    but it is reported without a guarantee, in the summary, the reports and exit code 4."""
    done, summary = _premise_case(tmp_path, "wrong-prior", {"true_parameter": [1.5]})
    assert done.returncode == 4, done.stderr
    assert ("ampc: without a guarantee (wrong-prior): the premises did not hold: MPC: 3 "
            "parameter outside prior (exit code 4)") in done.stderr
    audit = summary["audit"]["MPC"]
    assert audit["parameter_outside_prior"] == 3  # every step of the quick run
    assert audit["disturbance_outside_set"] == 0
    report = (tmp_path / "res" / "report.md").read_text(encoding="utf-8")
    assert "Without a guarantee" in report and "MPC: 3 parameter outside prior" in report
    assert "Guarantee audit clean" not in report
    page = (tmp_path / "res" / "report.html").read_text(encoding="utf-8")
    assert '<tr class="unguaranteed"><td>MPC</td>' in page


def test_run_config_disturbance_outside_its_set_exit_4_without_a_guarantee(tmp_path):
    """The plant's disturbance is 100 times the declared W."""
    box = {"type": "box", "lower": [-0.1, -0.1], "upper": [0.1, 0.1]}
    done, summary = _premise_case(tmp_path, "big-w", {"disturbance": box})
    assert done.returncode == 4, done.stderr
    assert "without a guarantee (big-w)" in done.stderr
    audit = summary["audit"]["MPC"]
    assert audit["disturbance_outside_set"] > 0 and audit["parameter_outside_prior"] == 0
    # the same loop within its premises is clean (run in-process: the CLI's exit 0 on a
    # clean audit is test_run_config_clean_exit_0)
    from ampc.experiments.config import validate_config
    from ampc.experiments.registry import RunSpec
    from ampc.experiments.user_config import run_document

    doc = json.loads(json.dumps(SMALL))
    doc["uncertainty"]["disturbance"] = box
    output = run_document(validate_config(doc).document, RunSpec(seed=0, quick=True))
    assert output.audit["MPC"]["disturbance_outside_set"] == 0
    assert output.results["MPC"].audit.clean


def test_run_config_failure_exit_1_writes_nothing(tmp_path):
    """A disturbance too large for an invariant terminal tube fails the design."""
    doc = json.loads(json.dumps(SMALL))
    doc["uncertainty"]["disturbance"] = {"type": "box", "lower": [-2, -2], "upper": [2, 2]}
    doc["controllers"] = [{"type": "elastic_tube", "label": "tube"}]
    done = _ampc("run", "--config", str(_file(tmp_path, doc)), "--out", "res", cwd=tmp_path)
    assert done.returncode == 1, done.stderr
    assert "ampc: error: experiment 'small-loop' failed" in done.stderr
    assert not (tmp_path / "res").exists()


def test_bad_inputs_exit_2_and_create_nothing(tmp_path):
    bad = json.loads(json.dumps(SMALL))
    bad["system"]["A0"] = [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0]]
    unsafe = tmp_path / "unsafe.yaml"
    unsafe.write_text("name: !!python/object/apply:os.getcwd []\n", encoding="utf-8")
    cases = {
        "shape": (["run", "--config", str(_file(tmp_path, bad, "bad.yaml"))],
                  "system.A0: expected a 2x2 matrix of finite numbers, got 2x3"),
        "unsafe": (["run", "--config", str(unsafe)], "construct a Python object is refused"),
        "missing": (["run", "--config", "nope.yaml"], "config file nope.yaml: no such file"),
        "both": (["run", "nominal-linear", "--config", "x.yaml"],
                 "give either NAME or --config FILE, not both (got NAME 'nominal-linear' "
                 "and --config 'x.yaml')"),
        "neither": (["run"], "expected an experiment NAME"),
        "set": (["run", "--config", str(_file(tmp_path, SMALL)), "--set", "a=1"],
                "--set cannot be combined with --config"),
        "no campaign key": (["campaign", "--config", str(_file(tmp_path, SMALL))],
                            "campaign: missing"),
        "runs": (["campaign", "--config", str(_file(tmp_path, SMALL)), "--runs", "2"],
                 "--runs cannot be combined with --config"),
        "campaign NAME without runs": (["campaign", "nominal-linear"],
                                       "the following arguments are required: --runs"),
    }
    for case, (args, expected) in cases.items():
        out = tmp_path / f"out-{case.replace(' ', '-')}"
        done = _ampc(*args, "--out", str(out), cwd=tmp_path)
        assert done.returncode == 2, (case, done.stderr)
        assert expected in done.stderr, (case, done.stderr)
        assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr, case
        assert not out.exists(), case


def test_campaign_config_sweep_resume_and_refusal(tmp_path):
    """The one local-cluster campaign of these tests: a sweep of 2 points x 1 seed."""
    doc = {**SMALL, "name": "small-camp",
           "campaign": {"runs": 1, "workers": 1,
                        "sweep": {"uncertainty.true_parameter": [[0.5], [-0.5]]}}}
    path = _file(tmp_path, doc)
    done = _ampc("campaign", "--config", str(path), "--quick", "--out", "camp", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "small-camp: 2 runs (runs 0-1): 2 executed now" in done.stdout
    stats = json.loads((tmp_path / "camp" / "campaign.json").read_text())
    assert stats["ok"] == 2 and set(stats["metrics"]) == {
        "MPC @ true_parameter=[0.5]", "MPC @ true_parameter=[-0.5]"}
    assert all(v == 0 for a in stats["audit"].values() for v in a.values() if v is not None)
    rows = read_runs(tmp_path / "camp")
    assert [(r["run_index"], r["seed"], r["status"]) for r in rows] == [(0, 0, "ok"),
                                                                      (1, 1, "ok")]
    # The same file resumes: nothing left to run (no cluster started).
    again = _ampc("campaign", "--config", str(path), "--quick", "--out", "camp", cwd=tmp_path)
    assert again.returncode == 0 and "0 executed now, 2 already recorded" in again.stdout
    # A changed file is another campaign: refused for this folder, nothing written.
    doc["initial_state"] = [0.5, 0.0]
    changed = _ampc("campaign", "--config", str(_file(tmp_path, doc)), "--quick", "--out",
                    "camp", cwd=tmp_path)
    assert changed.returncode == 2 and "holds another campaign" in changed.stderr
    assert len(read_runs(tmp_path / "camp")) == 2


def test_config_schema_prints_a_valid_json_schema(tmp_path):
    done = _ampc("config-schema", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    schema = json.loads(done.stdout)
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.validate(SMALL, schema)
    assert set(schema["required"]) == {"name", "system", "uncertainty", "controllers",
                                       "simulation"}
