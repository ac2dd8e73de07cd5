"""``ampc export``: a controller of a configuration file written as C sources."""

from __future__ import annotations

import json
from pathlib import Path

from ampc import cli

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
EXAMPLE = EXAMPLES / "mass_spring_damper.yaml"


def _level_terminal_tube_config(tmp_path: Path) -> Path:
    """The example with the homothetic level terminal tube (the RPI one is refused)."""
    import yaml

    doc = yaml.safe_load(EXAMPLE.read_text())
    for c in doc["controllers"]:
        if c["type"] == "homothetic_tube":
            c["terminal_set"] = "level"
    path = tmp_path / "level.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_export_writes_the_sources_of_a_config_controller(tmp_path, capsys):
    out = tmp_path / "homothetic"
    rc = cli.main(["export", "--config", str(_level_terminal_tube_config(tmp_path)),
                   "--controller", "homothetic (adaptive)", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    manifest = json.loads((out / "ampc_export.json").read_text())
    assert manifest["controller"] == "HomotheticTubeMPC" and manifest["n_x"] == 2
    assert [p["name"] for p in manifest["parameters"]] == ["theta_hat", "vertices"]
    assert "int ampc_step(const double *state" in (out / "ampc.h").read_text()
    assert "entry point: ampc_step(state[2]" in capsys.readouterr().out


def test_export_refusals_are_one_line_and_write_nothing(tmp_path, capsys):
    for label, message in (("adaptive (Alg. 3.1)", "LMI (SDP)"),
                           ("homothetic (adaptive)", "terminal_set='level'"),
                           ("nope", "no controller labelled 'nope'")):
        out = tmp_path / "x"
        rc = cli.main(["export", "--config", str(EXAMPLE), "--controller", label,
                       "--out", str(out)])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and message in err[0], err
        assert not out.exists()
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "f").write_text("x")
    rc = cli.main(["export", "--config", str(EXAMPLE), "--controller", "elastic (robust)",
                   "--out", str(tmp_path / "full")])
    assert rc == 2 and "not an empty folder" in capsys.readouterr().err


def test_export_of_the_self_triggered_min_max_mpc_names_the_scheduler(tmp_path, capsys):
    rc = cli.main(["export", "--config", str(EXAMPLES / "pendulum_drift.yaml"),
                   "--controller", "ST-AMPC (adaptive)", "--out", str(tmp_path / "st")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "scheduler" in err[0], err
    assert not (tmp_path / "st").exists()
