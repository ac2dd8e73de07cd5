"""docs/config.md: its annotated example is a valid configuration that runs with a clean
audit, and every key, kind and type of the schema is documented there."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

from ampc.experiments.config import (
    CONTROLLER_TYPES,
    ESTIMATOR_TYPES,
    FUNCTIONS,
    SYSTEM_KINDS,
    config_schema,
    validate_config,
)
from ampc.experiments.registry import RunSpec
from ampc.experiments.results import audit_problems
from ampc.experiments.user_config import config_experiment

DOC = Path(__file__).resolve().parents[2] / "docs" / "config.md"


def _yaml_blocks() -> list[str]:
    return re.findall(r"```yaml\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.S)


def test_the_annotated_example_validates_and_runs_clean():
    (full,) = [b for b in _yaml_blocks() if b.startswith("name:")]
    config = validate_config(yaml.safe_load(full))
    assert len(config.points) == 4  # the sweep: 2 true parameters x 2 horizons
    output = config_experiment(config).run(RunSpec(seed=0, quick=True))
    assert set(output.metrics) == {"robust", "adaptive"}
    audit = {label: dict(counts) for label, counts in output.audit.items()}
    assert audit_problems(audit) == [], audit


def test_the_sweep_example_applies_to_the_annotated_example():
    blocks = _yaml_blocks()
    (full,) = [b for b in blocks if b.startswith("name:")]
    (sweep,) = [b for b in blocks if b.startswith("campaign:")]
    doc = yaml.safe_load(full)
    doc["uncertainty"]["true_parameter"] = [0.3]
    sweep_doc = yaml.safe_load(sweep)
    sweep_doc["campaign"]["sweep"]["uncertainty.true_parameter"] = [[0.3], [0.0]]
    doc.update(sweep_doc)
    assert len(validate_config(doc).points) == 4


def test_every_key_kind_and_type_is_documented():
    text = DOC.read_text(encoding="utf-8")
    schema = config_schema()
    names = [*schema["properties"], *SYSTEM_KINDS, *CONTROLLER_TYPES, *ESTIMATOR_TYPES,
             *FUNCTIONS, "box", "polytope", "ellipsoid", "zonotope", "disc", "none"]
    for section in ("constraints", "uncertainty", "simulation", "campaign"):
        names += list(schema["properties"][section]["properties"])
    missing = [n for n in names if f"`{n}`" not in text]
    assert not missing, missing
