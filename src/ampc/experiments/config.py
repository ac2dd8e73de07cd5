"""Configuration files of user-defined closed loops: schema, safe loading, validation.

Inside
------
* :func:`config_schema`: the JSON Schema (draft 2020-12) of a configuration file, as
  ``ampc config-schema`` prints it.
* :func:`load_config`: read a YAML (or JSON) file with a safe loader, validate it and
  return a :class:`UserConfig`; :func:`validate_config` does the same for a mapping.
* :class:`ConfigError`: one line naming the offending key path and what was expected,
  e.g. ``system.A0: expected a 2x2 matrix of finite numbers, got 2x3``.

What is checked, before any work starts
---------------------------------------
1. The file is read with a safe YAML loader (a subclass of :class:`yaml.SafeLoader`):
   no tag constructs a Python object (``!!python/object`` is refused), a key given twice
   in one mapping is refused, and exponent numbers such as ``5e-3`` are numbers (as in
   YAML 1.2 and JSON). Nothing in a file is ever evaluated as code: nonlinear terms are
   structured data (a coefficient, a function from a fixed list, a state index).
2. Structure, against :func:`config_schema` (``jsonschema``): every key known (an
   unknown key is refused with the list of the allowed ones), every value of its type,
   numbers in their ranges, the kinds and types of the tagged unions.
3. Meaning: every number finite; matrix shapes against ``n_x``, ``n_u``, ``n_theta``
   (taken from ``system``); sets non-empty and bounded (a box's ``lower <= upper``, a
   polytope by an LP), disturbance sets containing the origin, the true parameter in the
   parameter set, the initial state in the state constraints, weights positive
   (semi)definite, the controllers compatible with the system kind, every sweep point a
   valid configuration in its turn.

The validated document (defaults filled in) is kept as plain JSON data in
:attr:`UserConfig.document`; the objects (system, sets, controllers) are built from it by
:mod:`ampc.experiments.user_config` when the run starts, so a configuration travels to
campaign workers as data.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ampc.errors import AmpcError

__all__ = [
    "CONTROLLER_TYPES",
    "DEFAULT_HORIZON",
    "ESTIMATOR_TYPES",
    "FUNCTIONS",
    "MAX_DEPTH",
    "MAX_NODES",
    "MAX_SWEEP_POINTS",
    "SYSTEM_KINDS",
    "ConfigError",
    "UserConfig",
    "apply_override",
    "build_set",
    "config_schema",
    "expression_model",
    "expression_rhs_of",
    "system_names",
    "load_config",
    "validate_config",
]

#: System kinds a configuration can describe.
SYSTEM_KINDS = ("linear_parametric", "affine_nonlinear", "nonlinear", "unicycle")
#: The kinds whose system is (2.13), run by the min-max MPC.
NONLINEAR_KINDS = ("affine_nonlinear", "nonlinear")
#: The functions a nonlinear term may apply to a state (no code is evaluated).
FUNCTIONS = ("identity", "sin", "cos", "tanh", "square")
#: Controller types, and the system kinds each accepts.
CONTROLLER_TYPES: dict[str, tuple[str, ...]] = {
    "nominal": ("linear_parametric",),
    "elastic_tube": ("linear_parametric",),
    "homothetic_tube": ("linear_parametric",),
    "adaptive_elastic_tube": ("linear_parametric",),
    "self_triggered_minmax": NONLINEAR_KINDS,
    "nonlinear_mpc": NONLINEAR_KINDS,
    "lipschitz_nmpc": ("nonlinear",),
    "almpc": ("unicycle",),
    "rmpc": ("unicycle",),
}
#: Estimator types, and the controller types each can feed.
ESTIMATOR_TYPES: dict[str, tuple[str, ...]] = {
    "polytopic": ("homothetic_tube", "adaptive_elastic_tube"),
    "filtered_rls": ("homothetic_tube", "adaptive_elastic_tube"),
    "zonotopic": ("self_triggered_minmax",),
    "deadzone_rls": ("almpc",),
}
#: Controllers that learn (need an estimator); the default estimator of each.
_DEFAULT_ESTIMATOR = {"homothetic_tube": "polytopic", "adaptive_elastic_tube": "polytopic",
                      "self_triggered_minmax": "zonotopic", "almpc": "deadzone_rls"}
#: Prediction horizon when the file gives none.
DEFAULT_HORIZON = 10
#: Sweep points accepted unless ``campaign.max_sweep_points`` raises it (each point is
#: validated as a configuration of its own before anything runs).
MAX_SWEEP_POINTS = 1000
_QP_SOLVERS = ("daqp", "osqp", "clarabel", "piqp", "highs")
_NAME_PATTERN = r"^[a-z0-9][a-z0-9_-]{0,63}$"
_LABEL_PATTERN = r"^[^/\n\r\t]{1,40}$"


class ConfigError(AmpcError, ValueError):
    """A configuration file that cannot be run: one line naming the key path."""


# ------------------------------------------------------------------------------ schema

_NUM = {"type": "number"}
_POS = {"type": "number", "exclusiveMinimum": 0}
_NONNEG = {"type": "number", "minimum": 0}
_VEC = {"type": "array", "items": _NUM, "minItems": 1}
_MAT = {"type": "array", "items": _VEC, "minItems": 1}


def _obj(properties: Mapping[str, Any], required: Sequence[str] = (), doc: str = "") -> dict:
    schema: dict[str, Any] = {"type": "object", "properties": dict(properties),
                              "additionalProperties": False}
    if required:
        schema["required"] = list(required)
    if doc:
        schema["description"] = doc
    return schema


def _default(schema: dict, value: Any, doc: str = "") -> dict:
    """``schema`` annotated with its default (and meaning): shown by ``ampc config-schema``."""
    out = {**schema, "default": value}
    if doc:
        out["description"] = doc
    return out


def _described(schema: dict, doc: str) -> dict:
    """``schema`` with a description (a default that depends on other keys)."""
    return {**schema, "description": doc}


def _tagged(tag: str, branches: Mapping[str, dict], doc: str = "") -> dict:
    """An object whose ``tag`` key selects one of ``branches`` (each a full object schema)."""
    schema: dict[str, Any] = {
        "type": "object",
        "required": [tag],
        "properties": {tag: {"enum": list(branches)}},
        "allOf": [
            {"if": {"properties": {tag: {"const": name}}, "required": [tag]}, "then": branch}
            for name, branch in branches.items()
        ],
    }
    if doc:
        schema["description"] = doc
    return schema


def _set_schema(types: Sequence[str], doc: str) -> dict:
    branches = {
        "box": _obj({"type": {"const": "box"}, "lower": _VEC, "upper": _VEC},
                    ("type", "lower", "upper"), "{x : lower <= x <= upper}"),
        "polytope": _obj({"type": {"const": "polytope"}, "A": _MAT, "b": _VEC},
                         ("type", "A", "b"), "{x : A x <= b}, bounded and non-empty"),
        "ellipsoid": _obj({"type": {"const": "ellipsoid"}, "center": _VEC, "shape": _MAT},
                          ("type", "center", "shape"),
                          "{c + L z : |z| <= 1}, shape = L L' (SPD)"),
        "zonotope": _obj({"type": {"const": "zonotope"}, "center": _VEC, "generators": _MAT},
                         ("type", "center", "generators"),
                         "{c + S xi : |xi|_inf <= 1}, generators S of shape (n, m)"),
        "disc": _obj({"type": {"const": "disc"}, "radius": _NONNEG,
                      "distribution": _default({"enum": ["uniform_disc", "boundary"]},
                                               "uniform_disc")},
                     ("type", "radius"),
                     "unicycle only: position disturbance |d| <= radius (eq. (6.6))"),
        "none": _obj({"type": {"const": "none"}}, ("type",), "no disturbance"),
    }
    return _tagged("type", {t: branches[t] for t in types}, doc)


_TERM = _obj({"coef": _NUM, "fn": {"enum": list(FUNCTIONS)},
              "state": {"type": "integer", "minimum": 0}}, ("coef", "fn", "state"),
             "coef * fn(x[state])")
_TERMS = {"type": "array", "items": _TERM}

_IDENT = {"type": "string", "pattern": r"^[A-Za-z_][A-Za-z0-9_]*$"}
_NAMES = {"type": "array", "items": _IDENT, "minItems": 1}
#: Optional names and units of a system's signals (every kind with matrices or expressions).
_NAMING = {
    "states": _described(_NAMES, "names of the states (default x1, x2, ...)"),
    "inputs": _described(_NAMES, "names of the inputs (default u1, ...)"),
    "parameters": _described(_NAMES, "names of the uncertain parameters (default theta1, ...)"),
    "units": {"type": "object", "additionalProperties": {"type": "string"},
              "description": "unit of any declared name (and of time), e.g. {x1: m, "
              "time: s}: axis labels and result columns"},
}
_EXPR = {"type": ["string", "number"]}

_SYSTEMS = {
    "linear_parametric": _obj(
        {"kind": {"const": "linear_parametric"}, **_NAMING,
         "time": _default({"enum": ["discrete", "continuous"]}, "discrete",
                          "continuous: A0, B0, A, B are of xdot = ..., sampled with dt by "
                          "zero-order hold (exact; an uncertain A is refused)"),
         "A0": _MAT, "B0": _MAT,
         "A": {"type": "array", "items": _MAT,
               "description": "A_i, one per parameter (default: zero matrices)"},
         "B": {"type": "array", "items": _MAT,
               "description": "B_i, one per parameter (default: zero matrices)"},
         "dt": _default(_POS, 1.0, "sampling period")},
        ("kind", "A0", "B0"),
        "x+ = (A0 + sum_i theta_i A_i) x + (B0 + sum_i theta_i B_i) u + w, eq. (3.1)"),
    "affine_nonlinear": _obj(
        {"kind": {"const": "affine_nonlinear"}, **_NAMING,
         "A": _MAT, "B": _MAT,
         "f_terms": {"type": "array", "items": _TERMS,
                     "description": "row i: nonlinear terms added to f_i"},
         "g": {"type": "array", "items": {"type": "array", "items": _TERMS},
               "minItems": 1, "description": "n_x rows of n_v entries, each a list of terms"},
         "dt": _default(_POS, 1.0, "sampling period")},
        ("kind", "A", "B", "g"),
        "x+ = f(x, u) + g(x) v + d with f = A x + B u + f_terms, eq. (2.13)"),
    "nonlinear": _obj(
        {"kind": {"const": "nonlinear"}, **_NAMING,
         "states": _described(_NAMES, "names of the states"),
         "inputs": _described(_NAMES, "names of the inputs"),
         "constants": {"type": "object", "additionalProperties": _NUM,
                       "description": "known numbers by name, usable in the expressions"},
         "dynamics": {"type": "array", "items": _EXPR, "minItems": 1,
                      "description": "one expression per state of the names, numbers, "
                      "+ - * / **, parentheses and sin cos tan asin acos atan sinh cosh "
                      "tanh exp log sqrt abs atan2: x+ (time: discrete) or xdot "
                      "(time: continuous); affine in the parameters"},
         "outputs": {"type": "object", "additionalProperties": _EXPR,
                     "description": "output name -> expression of the states and inputs, "
                     "recorded in the run"},
         "time": _default({"enum": ["discrete", "continuous"]}, "discrete"),
         "discretisation": _obj(
             {"method": _default({"enum": ["rk4", "euler"]}, "rk4"),
              "substeps": _default({"type": "integer", "minimum": 1, "maximum": 1000}, 1)},
             (), "how a continuous-time model is sampled over dt"),
         "dt": _default(_POS, 1.0, "sampling period")},
        ("kind", "states", "inputs", "parameters", "dynamics"),
        "x+ = F(x, u, v) + d from expressions (affine in v: the form (2.13))"),
    "unicycle": _obj(
        {"kind": {"const": "unicycle"},
         "waypoints": _MAT, "period": _POS,
         "start_offset": _default(_VEC, [0.0, 0.0, 0.0],
                                  "start = reference at t = 0 + (dx, dy, dtheta)")},
        ("kind", "waypoints", "period"),
        "differential-drive robot (6.1)-(6.6) on the closed trigonometric path through the "
        "waypoints; head-point distance r* unknown"),
}

_ESTIMATORS = {
    "polytopic": _obj({"type": {"const": "polytopic"},
                       "directions": _default({"enum": ["parameter_set", "exact"]},
                                              "parameter_set")}, ("type",),
                      "set membership (2.16)-(2.17)"),
    "filtered_rls": _obj({"type": {"const": "filtered_rls"}, "lam": _default(_POS, 0.5),
                          "Gamma0": _default(_POS, 1.0)},
                         ("type",), "filtered RLS set membership (3.4)-(3.11)"),
    "zonotopic": _obj({"type": {"const": "zonotopic"}}, ("type",), "Algorithm 4.1"),
    "deadzone_rls": _obj({"type": {"const": "deadzone_rls"}}, ("type",),
                         "dead-zone RLS (6.11)"),
}
_ESTIMATOR = _tagged("type", _ESTIMATORS, "the parameter estimator of a learning controller")

_COMMON_CONTROLLER = {"label": {"type": "string", "pattern": _LABEL_PATTERN}}
#: Tracking keys of the linear controllers (LinearMPC, the tube MPCs).
_TRACKING = {
    "setpoint": _described(_VEC, "value r of tracked x to reach (default: regulation to the "
                           "origin); refused when it has no admissible steady state"),
    "tracked": _described(_MAT, "C_r of the tracked quantity C_r x (default: the state)"),
}
_TUBE = {**_COMMON_CONTROLLER, **_TRACKING, "solver": _default({"enum": list(_QP_SOLVERS)}, "daqp"),
         "contraction": _default({"type": "number", "exclusiveMinimum": 0,
                                  "exclusiveMaximum": 1}, None,
                                 "lambda of the tube shape; not given: chosen by the design "
                                 "search (largest k = 0 feasible region)"),
         "terminal_set": _default({"enum": ["rpi", "level"]}, "rpi",
                                  "rpi: terminal tube sizes in the RPI set of the tube "
                                  "dynamics; level: the single level {V x <= gamma 1}"),
         "terminal_steps": _default({"type": "integer", "minimum": 0}, 0,
                                    "M: tube steps before the terminal set")}
_ALMPC = {**_COMMON_CONTROLLER, "solver": _default({"enum": ["ipopt", "sqp"]}, "ipopt"),
          "T": _default({"type": "integer", "minimum": 1}, 5, "prediction horizon"),
          "dt": _default(_POS, 0.1), "v_max": _default(_POS, 0.6),
          "omega_max": _default(_POS, 0.39269908169872414), "epsilon": _POS,
          "xi_x": {"type": "number", "exclusiveMinimum": 1},
          "xi_e": _NONNEG, "xi_alpha": _POS, "penalty": _POS}
_CONTROLLERS = {
    "nominal": _obj({"type": {"const": "nominal"}, **_COMMON_CONTROLLER, **_TRACKING,
                     "theta": _VEC, "solver": _default({"enum": list(_QP_SOLVERS)}, "daqp"),
                     "terminal_set": _default({"enum": ["none", "maximal_invariant"]},
                                              "none")},
                    ("type", "label"),
                    "LinearMPC (2.12) on A(theta), B(theta); theta default: centre of Theta_0"),
    "elastic_tube": _obj({"type": {"const": "elastic_tube"}, **_TUBE}, ("type", "label"),
                         "robust elastic tube MPC (RMPC1), Theta_0 fixed"),
    "homothetic_tube": _obj({"type": {"const": "homothetic_tube"}, **_TUBE,
                             "estimator": _ESTIMATOR}, ("type", "label"),
                            "homothetic tube MPC (RMPC2) with a learned set"),
    "adaptive_elastic_tube": _obj({"type": {"const": "adaptive_elastic_tube"}, **_TUBE,
                                   "simplified": _default({"type": "boolean"}, False),
                                   "estimator": _ESTIMATOR}, ("type", "label"),
                                  "Algorithm 3.1 (simplified: Remark 3.4)"),
    "self_triggered_minmax": _obj(
        {"type": {"const": "self_triggered_minmax"}, **_COMMON_CONTROLLER,
         "adaptive": _default({"type": "boolean"}, True),
         "H_max": _described({"type": "integer", "minimum": 1},
                             "largest triggering interval, at most horizon - 1 (default "
                             "horizon - 1)"),
         "beta_bar": _default({"type": "number", "exclusiveMinimum": 1}, 1.07),
         "solver": _default({"enum": ["ipopt", "sqp"]}, "ipopt"),
         "estimator": _ESTIMATOR,
         "terminal": _obj({"design": {"type": "boolean"}, "P": _MAT, "K": _MAT, "S": _MAT,
                           "level": _POS}, (),
                          "terminal ingredients of Assumption 2.1: P, K, S, level, or "
                          "design: true to compute them")},
        ("type", "label", "terminal"),
        "Algorithm 4.2 (adaptive: ST-AMPC; else ST-RMPC); H_max = 1 is periodic"),
    "nonlinear_mpc": _obj(
        {"type": {"const": "nonlinear_mpc"}, **_COMMON_CONTROLLER,
         "theta": _described(_VEC, "the model's parameter (default: centre of the box V)"),
         "solver": _default({"enum": ["ipopt", "sqp"]}, "ipopt")},
        ("type", "label"),
        "NonlinearMPC (2.12) on f + g theta, terminal weight the DARE solution at the origin "
        "(nominal: no robustness guarantee)"),
    "lipschitz_nmpc": _obj(
        {"type": {"const": "lipschitz_nmpc"}, **_COMMON_CONTROLLER,
         "solver": _default({"enum": ["ipopt", "sqp"]}, "ipopt"),
         "kappa": _default(_NONNEG, 0.1, "decay rate of Remark 5.1's terminal Lyapunov "
                           "equation"),
         "epsilon": _described(_POS, "terminal level (default: half the largest level whose "
                               "set keeps the constraints, terminal_level_bounds)"),
         "L": _described(_POS, "P-norm Lipschitz constant of f in x (default: sampled over "
                         "the constraint box, an estimate)"),
         "omega_bar": _described(_NONNEG, "P-norm bound of the model error f(x, u, v) - "
                                 "f(x, u, v_c) over V (default: sampled, an estimate)"),
         "samples": _default({"type": "integer", "minimum": 1, "maximum": 100000}, 2000,
                             "sample points of the sampled L and omega_bar")},
        ("type", "label"),
        "Lipschitz-tightened robust NMPC, Alg. 5.1 (time: continuous; model at the centre "
        "v_c of V; conditions (5.12) in the audit as assumptions_hold)"),
    "almpc": _obj({"type": {"const": "almpc"}, **_ALMPC, "estimator": _ESTIMATOR},
                  ("type", "label"), "adaptive learning MPC, Algorithm 6.1"),
    "rmpc": _obj({"type": {"const": "rmpc"}, **_ALMPC}, ("type", "label"),
                 "robust counterpart of ALMPC (fixed r = centre of R_0)"),
}

def config_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a configuration file.

    Structure only (keys, types, ranges, tagged unions); shapes, finiteness and set
    non-emptiness are checked by :func:`validate_config` beyond it.
    """
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "https://ampc.invalid/config.schema.json",
        "title": "ampc configuration file",
        "description": "A user-defined closed loop (or comparison of controllers) for "
        "'ampc run --config FILE' and a campaign over it for 'ampc campaign --config FILE'.",
        "type": "object",
        "additionalProperties": False,
        "required": ["name", "system", "uncertainty", "controllers", "simulation"],
        "properties": {
            "name": {"type": "string", "pattern": _NAME_PATTERN,
                     "description": "result folder name: lower-case letters, digits, - and _"},
            "title": {"type": "string"},
            "system": _tagged("kind", _SYSTEMS, "the plant model"),
            "constraints": _obj(
                {"state": _set_schema(("box", "polytope"), "x in X"),
                 "input": _set_schema(("box", "polytope"), "u in U"),
                 "mixed": _obj({"F": _MAT, "G": _MAT}, ("F", "G"), "F x + G u <= 1 (3.2)")},
                doc="state, input and mixed constraints (unicycle: input box only)"),
            "uncertainty": _obj(
                {"parameter_set": _set_schema(("box", "polytope", "ellipsoid"),
                                              "Theta_0 (linear), V (nonlinear), R_0 (unicycle)"),
                 "true_parameter": _VEC,
                 "drift": _obj({"rate": _NONNEG}, ("rate",),
                               "affine_nonlinear: |v+ - v| <= rate, v stays in the box V"),
                 "disturbance": _set_schema(("box", "zonotope", "disc", "none"),
                                            "W (linear), D (nonlinear), disc (unicycle)")},
                ("parameter_set",), "uncertainty sets and the true parameter"),
            "plant": _obj(
                {"true_parameter": _described(_VEC, "the plant's true parameter, may lie "
                                              "outside uncertainty.parameter_set (not "
                                              "affine_nonlinear)"),
                 "disturbance": _set_schema(("box", "zonotope", "disc", "none"),
                                            "the plant's disturbance, may exceed "
                                            "uncertainty.disturbance")},
                (), "the true system where it departs from the declared uncertainty: a "
                "test beyond the premises of the guarantee; the audit counts the broken "
                "premises and the run is reported without a guarantee (exit code 4)"),
            "initial_state": _VEC,
            "cost": _obj({"Q": _described(_MAT, "n_x x n_x, symmetric PSD (default I)"),
                          "R": _described(_MAT, "n_u x n_u, symmetric PD (default I)")},
                         (), "stage weights x'Qx + u'Ru"),
            "horizon": _default({"type": "integer", "minimum": 1}, DEFAULT_HORIZON,
                                "prediction horizon N"),
            "controllers": {"type": "array", "minItems": 1,
                            "items": _tagged("type", _CONTROLLERS, "one controller")},
            "simulation": _obj(
                {"steps": {"type": "integer", "minimum": 1, "maximum": 100000},
                 "quick_steps": _described({"type": "integer", "minimum": 1,
                                            "maximum": 100000},
                                           "steps of --quick (default min(steps, 5))"),
                 "seed": _default({"type": "integer", "minimum": 0, "maximum": 2**62}, 0)},
                ("steps",), "closed-loop length (--quick: quick_steps) and seed"),
            "campaign": _obj(
                {"runs": {"type": "integer", "minimum": 1, "maximum": 100000},
                 "seed": _default({"type": "integer", "minimum": 0, "maximum": 2**62}, 0,
                                  "seed of run 0; run i has seed + i"),
                 "workers": _default({"type": "integer", "minimum": 1, "maximum": 1024}, 2),
                 "scheduler": {"type": "string",
                               "description": "address of a Dask scheduler (default: a "
                               "local cluster)"},
                 "sample_true_parameter": _default({"type": "boolean"}, False,
                                                   "draw each run's true parameter "
                                                   "uniformly in the parameter set"),
                 "max_runs": _default({"type": "integer", "minimum": 1}, 100_000,
                                      "most runs (runs x sweep points) accepted; raise it "
                                      "for a bigger campaign"),
                 "max_sweep_points": _default({"type": "integer", "minimum": 1},
                                              MAX_SWEEP_POINTS,
                                              "most sweep points accepted; raise it for a "
                                              "bigger sweep"),
                 "worker_timeout": _default(_POS, 60.0,
                                            "seconds without any Dask worker before the "
                                            "campaign stops"),
                 "sweep": {"type": "object",
                           "additionalProperties": {"type": "array", "minItems": 1},
                           "description": "dotted key path -> list of values; the runs are "
                           "repeated for every combination"}},
                ("runs",), "Monte Carlo campaign: runs per sweep point (seeds seed, "
                "seed+1, ...)"),
        },
    }


# ----------------------------------------------------------------------- safe loading


class _SafeLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` with YAML 1.2 floats (``5e-3``) and duplicate keys refused."""


_SafeLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def _construct_mapping(loader: Any, node: Any, deep: bool = False) -> dict:
    loader.flatten_mapping(node)
    mapping: dict[Any, Any] = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if not isinstance(key, str):
            raise yaml.constructor.ConstructorError(
                None, None, f"keys must be text, got {key!r}", key_node.start_mark)
        if key in mapping:
            raise yaml.constructor.ConstructorError(
                None, None, f"key {key!r} is given twice", key_node.start_mark)
        mapping[key] = loader.construct_object(value_node, deep=deep)
    return mapping


_SafeLoader.add_constructor("tag:yaml.org,2002:map", _construct_mapping)


#: Deepest nesting of lists and mappings a configuration may have (the deepest key of
#: the schema is 6 levels down).
MAX_DEPTH = 32
#: Most nodes (scalars, lists, mappings) a configuration may have once every YAML alias is
#: expanded: an alias bomb of a few hundred bytes is refused before it is walked.
MAX_NODES = 200_000


def _event_position(stack: list[list[Any]]) -> str:
    """The key path of the node being parsed (frames: ``[kind, key or index, ...]``)."""
    parts: list[Any] = []
    for frame in stack:
        if frame[0] == "map" and frame[1] is not None:
            parts.append(frame[1])
        elif frame[0] == "seq":
            parts.append(max(frame[1], 0))
    return _path_text(parts)


def _check_events(text: str, path: Path) -> None:
    """Refuse a document nested deeper than :data:`MAX_DEPTH` or expanding (with its
    aliases) to more than :data:`MAX_NODES` nodes, from the parser's events alone (one
    pass over the text: nothing is constructed or walked)."""
    # frame: [kind, key (map) or index (seq), expecting a key (map), nodes, anchor]
    stack: list[list[Any]] = []
    sizes: dict[str, int] = {}
    total = 0

    def where(mark: Any) -> str:
        return f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""

    def add(nodes: int, event: Any) -> None:
        nonlocal total
        total += nodes
        if total > MAX_NODES:
            raise ConfigError(
                f"config file {path}{where(event.start_mark)}: {_event_position(stack)}: the "
                f"document expands to more than {MAX_NODES:,} values (YAML aliases "
                "repeating aliases?); a configuration is refused above that")
        if stack:
            frame = stack[-1]
            frame[3] += nodes
            if frame[0] == "map":
                frame[2] = not frame[2]

    try:
        for event in yaml.parse(text, Loader=_SafeLoader):
            if isinstance(event, yaml.ScalarEvent):
                if stack and stack[-1][0] == "map" and stack[-1][2]:
                    stack[-1][1] = event.value  # a key: the path of the value after it
                elif stack and stack[-1][0] == "seq":
                    stack[-1][1] += 1
                add(1, event)
                if event.anchor:
                    sizes[event.anchor] = 1
            elif isinstance(event, yaml.AliasEvent):
                if stack and stack[-1][0] == "seq":
                    stack[-1][1] += 1
                add(sizes.get(event.anchor, 1), event)
            elif isinstance(event, yaml.MappingStartEvent | yaml.SequenceStartEvent):
                if stack and stack[-1][0] == "seq":
                    stack[-1][1] += 1
                if len(stack) >= MAX_DEPTH:
                    raise ConfigError(
                        f"config file {path}{where(event.start_mark)}: "
                        f"{_event_position(stack)}: nested deeper than {MAX_DEPTH} levels")
                kind = "map" if isinstance(event, yaml.MappingStartEvent) else "seq"
                stack.append([kind, None if kind == "map" else -1, True, 0, event.anchor])
            elif isinstance(event, yaml.MappingEndEvent | yaml.SequenceEndEvent):
                frame = stack.pop()
                nodes = frame[3] + 1
                if frame[4]:
                    sizes[frame[4]] = nodes
                total -= frame[3]  # counted once: in the container's own count below
                add(nodes, event)
    except yaml.YAMLError:
        return  # reported with its position by the loader


def _read_document(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"config file {path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {path}: is a folder, expected a YAML file") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config file {path}: not UTF-8 text") from None
    except OSError as exc:
        raise ConfigError(f"config file {path}: {exc.strerror or exc}") from None
    _check_events(text, path)
    try:
        return yaml.load(text, Loader=_SafeLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        if "python/" in str(exc):
            problem = ("a tag that would construct a Python object is refused (only plain "
                       "YAML data is read)")
        raise ConfigError(f"config file {path}{where}: not valid YAML: "
                          f"{' '.join(str(problem).split())}") from None


# -------------------------------------------------------------------------- messages


def _path_text(path: Sequence[Any]) -> str:
    text = ""
    for part in path:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text or "(top level)"


def _shown(value: Any, limit: int = 50) -> str:
    text = json.dumps(value) if _jsonable(value) else repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _jsonable(value: Any) -> bool:
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError):
        return False
    return True


_TYPE_WORDS = {"number": "a number", "integer": "an integer", "string": "text",
               "boolean": "true or false", "array": "a list", "object": "a mapping"}


def _schema_message(error: Any) -> str:
    """One line for a jsonschema error: the key path, what was expected, what was found."""
    where = _path_text(list(error.absolute_path))
    v, s, inst = error.validator, error.schema, error.instance
    if v == "additionalProperties":
        allowed = sorted(s.get("properties", {}))
        unknown = sorted(set(inst) - set(allowed)) if isinstance(inst, dict) else []
        keys = ", ".join(repr(k) for k in unknown)
        return f"{where}: unknown key {keys} (allowed: {', '.join(allowed)})"
    if v == "required":
        missing = [k for k in error.validator_value if k not in inst]
        return f"{where}: missing key {', '.join(map(repr, missing))}"
    if v == "type":
        expected = error.validator_value
        words = _TYPE_WORDS.get(expected, expected)
        return f"{where}: expected {words}, got {_shown(inst)}"
    if v in ("enum", "const"):
        options = error.validator_value if v == "enum" else [error.validator_value]
        return f"{where}: expected one of {', '.join(map(str, options))}, got {_shown(inst)}"
    bounds = {"minimum": ">=", "maximum": "<=", "exclusiveMinimum": ">",
              "exclusiveMaximum": "<"}
    if v in bounds:
        return f"{where}: expected a number {bounds[v]} {error.validator_value}, got {_shown(inst)}"
    if v == "minItems":
        return f"{where}: expected at least {error.validator_value} item(s), got {len(inst)}"
    if v == "maxItems":
        return f"{where}: expected at most {error.validator_value} item(s), got {len(inst)}"
    if v == "pattern":
        what = ("lower-case letters, digits, '-' and '_' (at most 64)"
                if error.validator_value == _NAME_PATTERN else
                "1-40 characters without '/' or line breaks")
        return f"{where}: expected {what}, got {_shown(inst)}"
    return f"{where}: {' '.join(error.message.split())}"


def _check_structure(document: Any) -> None:
    import jsonschema

    validator = jsonschema.Draft202012Validator(config_schema())
    errors = sorted(validator.iter_errors(document),
                    key=lambda e: (len(e.absolute_path), list(map(str, e.absolute_path))))
    if errors:
        # The shallowest error first: a wrong kind explains its branch's errors below it.
        first = errors[0]
        more = f" (and {len(errors) - 1} more problem(s))" if len(errors) > 1 else ""
        raise ConfigError(_schema_message(first) + more)


def _check_finite(value: Any, path: list[Any]) -> None:
    """Every number finite, nesting at most :data:`MAX_DEPTH`, at most :data:`MAX_NODES`
    values (a mapping of shared sub-lists counts each use); iterative, so no input
    reaches Python's recursion limit."""
    todo: list[tuple[Any, list[Any]]] = [(value, path)]
    count = 0
    while todo:
        item, where = todo.pop()
        count += 1
        if count > MAX_NODES:
            raise ConfigError(f"{_path_text(where)}: the configuration has more than "
                              f"{MAX_NODES:,} values; a configuration is refused above that")
        if isinstance(item, float) and not math.isfinite(item):
            raise ConfigError(f"{_path_text(where)}: expected a finite number, got {item}")
        if isinstance(item, dict | list) and len(where) >= MAX_DEPTH:
            raise ConfigError(f"{_path_text(where)}: nested deeper than {MAX_DEPTH} levels")
        if isinstance(item, dict):
            todo.extend((v, [*where, k]) for k, v in reversed(item.items()))
        elif isinstance(item, list):
            todo.extend((v, [*where, i]) for i, v in reversed(list(enumerate(item))))


# ---------------------------------------------------------------------- semantic checks


def _shape_text(value: Any) -> str:
    if not isinstance(value, list):
        return "a scalar"
    if value and all(isinstance(r, list) for r in value):
        widths = sorted({len(r) for r in value})
        if len(widths) > 1:
            return f"rows of lengths {', '.join(map(str, widths))}"
        return f"{len(value)}x{widths[0]}"
    return f"a vector of length {len(value)}"


def _matrix(path: str, value: Any, rows: int | None, cols: int | None) -> np.ndarray:
    want = f"{rows if rows is not None else 'n'}x{cols if cols is not None else 'm'}"
    ok = (isinstance(value, list) and value and all(isinstance(r, list) for r in value)
          and len({len(r) for r in value}) == 1)
    if ok:
        M = np.asarray(value, dtype=float)
        ok = (rows is None or M.shape[0] == rows) and (cols is None or M.shape[1] == cols)
        if ok:
            return M
    raise ConfigError(f"{path}: expected a {want} matrix of finite numbers, got "
                      f"{_shape_text(value)}")


def _vector(path: str, value: Any, n: int | None) -> np.ndarray:
    if isinstance(value, list) and all(not isinstance(v, list) for v in value):
        v = np.asarray(value, dtype=float)
        if n is None or v.size == n:
            return v
    want = f"a vector of {n} finite numbers" if n is not None else "a vector of numbers"
    raise ConfigError(f"{path}: expected {want}, got {_shape_text(value)}")


def build_set(path: str, spec: Mapping[str, Any], dim: int, *, origin: bool = False,
              interior: bool = False) -> Any:
    """The :mod:`ampc.sets` object of the set spec at key ``path``, checked non-empty and
    bounded (``origin``: containing the origin; ``interior``: a box or polytope with the
    origin in its interior)."""
    from ampc.sets import Ellipsoid, Polytope, Zonotope

    kind = spec["type"]
    if kind == "box":
        lo = _vector(f"{path}.lower", spec["lower"], dim)
        hi = _vector(f"{path}.upper", spec["upper"], dim)
        bad = np.flatnonzero(lo > hi)
        if bad.size:
            i = int(bad[0])
            raise ConfigError(f"{path}: empty set, expected lower <= upper, got lower[{i}] = "
                              f"{lo[i]:g} > upper[{i}] = {hi[i]:g}")
        S: Any = Polytope.box(lo, hi)
        if interior and not (np.all(lo < 0) and np.all(hi > 0)):
            raise ConfigError(f"{path}: expected a box with the origin inside "
                              f"(lower < 0 < upper), got lower {lo.tolist()}, upper {hi.tolist()}")
    elif kind == "polytope":
        A = _matrix(f"{path}.A", spec["A"], None, dim)
        b = _vector(f"{path}.b", spec["b"], A.shape[0])
        S = Polytope(A, b)
        if S.is_empty:
            raise ConfigError(f"{path}: empty set, expected a non-empty polytope A x <= b")
        if not S.is_bounded:
            raise ConfigError(f"{path}: expected a bounded polytope A x <= b")
        if interior and not np.all(b > 0):
            raise ConfigError(f"{path}: expected the origin inside (every b > 0)")
    elif kind == "ellipsoid":
        c = _vector(f"{path}.center", spec["center"], dim)
        L = _matrix(f"{path}.shape", spec["shape"], dim, dim)
        if not np.allclose(L, L.T) or np.min(np.linalg.eigvalsh(0.5 * (L + L.T))) <= 0:
            raise ConfigError(f"{path}.shape: expected a symmetric positive definite "
                              f"{dim}x{dim} matrix")
        S = Ellipsoid(c, L)
    elif kind == "zonotope":
        c = _vector(f"{path}.center", spec["center"], dim)
        G = _matrix(f"{path}.generators", spec["generators"], dim, None)
        S = Zonotope(c, G)
    else:  # pragma: no cover - the schema restricts the types
        raise ConfigError(f"{path}.type: unsupported set type {kind!r}")
    if origin and not bool(np.all(S.contains(np.zeros(dim), tol=1e-12))):
        raise ConfigError(f"{path}: expected a set containing the origin")
    return S


def _spd(path: str, value: Any, n: int, *, semidefinite: bool = False) -> np.ndarray:
    M = _matrix(path, value, n, n)
    eig = np.linalg.eigvalsh(0.5 * (M + M.T)) if np.allclose(M, M.T) else None
    if eig is None or (np.min(eig) < -1e-12 if semidefinite else np.min(eig) <= 0):
        what = "positive semidefinite" if semidefinite else "positive definite"
        raise ConfigError(f"{path}: expected a symmetric {what} {n}x{n} matrix")
    return M


def expression_model(s: Mapping[str, Any]) -> Any:
    """The :class:`~ampc.models.AffineNonlinearSystem` of a ``nonlinear`` system mapping.

    Raises
    ------
    ConfigError
        For a refused expression (its key path and column), names that clash, or
        dynamics that are not affine in the parameters.
    """
    from ampc.models.expressions import ExpressionError, expression_system

    disc = s.get("discretisation", {})
    try:
        return expression_system(
            s["states"], s["inputs"], s["dynamics"], parameters=s["parameters"],
            constants=s.get("constants"), outputs=s.get("outputs"), units=s.get("units"),
            continuous=s.get("time", "discrete") == "continuous", dt=float(s.get("dt", 1.0)),
            method=disc.get("method", "rk4"), substeps=int(disc.get("substeps", 1)),
            where="system.dynamics")
    except ExpressionError as exc:
        raise ConfigError(str(exc)) from None
    except ValueError as exc:  # names: Variables' checks
        raise ConfigError(f"system: {exc}") from None


#: Controllers that need the model in the form (2.13), affine in the parameters.
_AFFINE_CONTROLLERS = ("self_triggered_minmax", "nonlinear_mpc")


def expression_rhs_of(s: Mapping[str, Any]) -> Any:
    """``F(x, u, v)`` of a ``nonlinear`` system mapping (``xdot`` or ``x+`` as written).

    Raises
    ------
    ConfigError
        For a refused expression (its key path and column) or names that clash.
    """
    from ampc.models.expressions import ExpressionError, expression_rhs

    try:
        return expression_rhs(s["states"], s["inputs"], s["dynamics"],
                              parameters=s["parameters"], constants=s.get("constants"),
                              where="system.dynamics")
    except ExpressionError as exc:
        raise ConfigError(str(exc)) from None


def system_names(s: Mapping[str, Any], n: int, m: int, p: int) -> dict[str, Any]:
    """The keyword arguments naming a system (``state_names``, ..., ``units``), checked.

    Raises
    ------
    ConfigError
        A wrong count, a name used twice, or a unit of an undeclared name.
    """
    from ampc.models.naming import Variables

    names: dict[str, Any] = {"state_names": s.get("states"), "input_names": s.get("inputs"),
             "parameter_names": s.get("parameters"), "units": s.get("units")}
    keys = {"state_names": "states", "input_names": "inputs",
            "parameter_names": "parameters", "units": "units"}
    try:
        Variables.build(n, m, p, **names)
    except (TypeError, ValueError) as exc:
        text = str(exc)
        key = next((k for k in keys if text.startswith(k)), "units")
        raise ConfigError(f"system.{keys[key]}: {text.split(': ', 1)[-1]}") from None
    return {k: v for k, v in names.items() if v is not None}


def _dimensions(doc: dict) -> tuple[int, int, int]:
    """``(n_x, n_u, n_theta)`` from the system, its matrices checked."""
    s = doc["system"]
    kind = s["kind"]
    if kind == "nonlinear":
        if any(c.get("type") in _AFFINE_CONTROLLERS for c in doc.get("controllers", [])):
            expression_model(s)  # (2.13): affine in the parameters
        else:
            expression_rhs_of(s)
        n, m, p = len(s["states"]), len(s["inputs"]), len(s["parameters"])
        if p == 0:
            raise ConfigError("system.parameters: expected at least one uncertain parameter "
                              "(the robust controllers bound it)")
        system_names(s, n, m, p)
        return n, m, p
    if kind == "unicycle":
        W = _matrix("system.waypoints", s["waypoints"], None, 2)
        if W.shape[0] < 3:
            raise ConfigError(f"system.waypoints: expected at least 3 points, got {W.shape[0]}")
        if "start_offset" in s:
            _vector("system.start_offset", s["start_offset"], 3)
        return 3, 2, 1
    a_key, b_key = ("A0", "B0") if kind == "linear_parametric" else ("A", "B")
    A = s[a_key]
    n = len(A) if isinstance(A, list) else 0
    _matrix(f"system.{a_key}", A, n, n)
    B = _matrix(f"system.{b_key}", s[b_key], n, None)
    m = B.shape[1]
    if kind == "linear_parametric":
        A_list, B_list = s.get("A", []), s.get("B", [])
        p = max(len(A_list), len(B_list))
        if "A" in s and "B" in s and len(A_list) != len(B_list):
            raise ConfigError(f"system.B: expected {len(A_list)} matrices (one per parameter, "
                              f"as system.A), got {len(B_list)}")
        for i, Ai in enumerate(A_list):
            _matrix(f"system.A[{i}]", Ai, n, n)
        for i, Bi in enumerate(B_list):
            _matrix(f"system.B[{i}]", Bi, n, m)
        if p == 0:
            raise ConfigError("system: expected at least one uncertain parameter (system.A "
                              "and/or system.B lists)")
        system_names(s, n, m, p)
        if s.get("time") == "continuous" and any(np.any(np.asarray(Ai) != 0) for Ai in A_list):
            raise ConfigError("system.A: with time: continuous, an uncertain A is refused: the "
                              "sampled e^{A(theta) dt} is not affine in theta, so (3.1) would "
                              "not be exact (an uncertain B is)")
        return n, m, p
    g = s["g"]
    if len(g) != n:
        raise ConfigError(f"system.g: expected {n} rows (n_x), got {len(g)}")
    widths = {len(row) for row in g}
    if len(widths) != 1 or 0 in widths:
        raise ConfigError(f"system.g: expected {n} rows of equal, non-zero length (n_v), "
                          f"got lengths {sorted(widths)}")
    p = widths.pop()
    terms = [(f"system.g[{i}][{j}][{k}]", t) for i, row in enumerate(g)
             for j, cell in enumerate(row) for k, t in enumerate(cell)]
    f_terms = s.get("f_terms", [])
    if f_terms and len(f_terms) != n:
        raise ConfigError(f"system.f_terms: expected {n} rows (n_x), got {len(f_terms)}")
    terms += [(f"system.f_terms[{i}][{k}]", t) for i, row in enumerate(f_terms)
              for k, t in enumerate(row)]
    for where, term in terms:
        if term["state"] >= n:
            raise ConfigError(f"{where}.state: expected a state index in 0..{n - 1}, got "
                              f"{term['state']}")
    system_names(s, n, m, p)
    return n, m, p


def _check_plant(doc: dict, kind: str, n: int, p: int, allowed: tuple[str, ...]) -> None:
    """``plant``: the true system where it departs from the declared uncertainty."""
    plant = doc.get("plant", {})
    if "true_parameter" in plant:
        if kind == "affine_nonlinear":
            raise ConfigError("plant.true_parameter: not for system.kind affine_nonlinear "
                              "(its parameter drifts inside the box V; use "
                              "uncertainty.true_parameter for its start)")
        theta = _vector("plant.true_parameter", plant["true_parameter"], p)
        if kind == "unicycle" and theta[0] <= 0:
            raise ConfigError("plant.true_parameter: expected r* > 0")
    if "disturbance" in plant:
        dist = plant["disturbance"]
        if dist["type"] not in allowed:
            raise ConfigError(f"plant.disturbance.type: expected one of {', '.join(allowed)} "
                              f"for system.kind {kind}, got {dist['type']!r}")
        if dist["type"] in ("box", "zonotope"):
            build_set("plant.disturbance", dist, n)


def _check_semantics(doc: dict) -> None:
    kind = doc["system"]["kind"]
    n, m, p = _dimensions(doc)
    unc = doc["uncertainty"]
    Theta = build_set("uncertainty.parameter_set", unc["parameter_set"], p)
    if kind != "linear_parametric" and unc["parameter_set"]["type"] != "box":
        raise ConfigError(f"uncertainty.parameter_set: expected a box for system.kind {kind}, "
                          f"got a {unc['parameter_set']['type']}")
    if "true_parameter" in unc:
        theta = _vector("uncertainty.true_parameter", unc["true_parameter"], p)
        if not bool(np.all(Theta.contains(theta, tol=1e-12))):
            raise ConfigError(f"uncertainty.true_parameter: expected a point of "
                              f"uncertainty.parameter_set, got {theta.tolist()} outside it")
        if kind == "unicycle" and theta[0] <= 0:
            raise ConfigError("uncertainty.true_parameter: expected r* > 0")
    elif kind not in NONLINEAR_KINDS:
        raise ConfigError(f"uncertainty: missing key 'true_parameter' (needed for system.kind "
                          f"{kind}; affine_nonlinear draws it from the box when absent)")
    if "drift" in unc and kind not in NONLINEAR_KINDS:
        raise ConfigError(f"uncertainty.drift: only for system.kind affine_nonlinear, got "
                          f"{kind}")
    if kind == "unicycle":
        lo = np.asarray(unc["parameter_set"]["lower"], dtype=float)
        if lo[0] <= 0:
            raise ConfigError("uncertainty.parameter_set.lower: expected r > 0 (a head-point "
                              f"distance), got {lo[0]:g}")
    dist = unc.get("disturbance", {"type": "none"})
    allowed = ("disc", "none") if kind == "unicycle" else ("box", "zonotope", "none")
    if dist["type"] not in allowed:
        raise ConfigError(f"uncertainty.disturbance.type: expected one of "
                          f"{', '.join(allowed)} for system.kind {kind}, got {dist['type']!r}")
    if dist["type"] in ("box", "zonotope"):
        build_set("uncertainty.disturbance", dist, n, origin=True)
    _check_plant(doc, kind, n, p, allowed)

    cons = doc.get("constraints", {})
    if kind == "unicycle":
        extra = sorted(set(cons))
        if extra:
            raise ConfigError(f"constraints.{extra[0]}: the unicycle's input bounds are "
                              "controller settings (v_max, omega_max); no constraints here")
    else:
        if not cons:
            raise ConfigError("constraints: expected state/input constraints (a tube or "
                              "min-max MPC guarantees nothing without them)")
        for key, dim in (("state", n), ("input", m)):
            if key in cons:
                build_set(f"constraints.{key}", cons[key], dim, interior=True)
        if "mixed" in cons:
            F = _matrix("constraints.mixed.F", cons["mixed"]["F"], None, n)
            _matrix("constraints.mixed.G", cons["mixed"]["G"], F.shape[0], m)
            if kind != "linear_parametric":
                raise ConfigError("constraints.mixed: only for system.kind linear_parametric")
        if kind in NONLINEAR_KINDS:
            for key in ("state", "input"):
                spec = cons.get(key)
                if spec is None or spec["type"] != "box" or not np.allclose(
                        np.asarray(spec["lower"]), -np.asarray(spec["upper"])):
                    raise ConfigError(f"constraints.{key}: expected a symmetric box "
                                      "(lower = -upper) for the min-max MPC")
        if "initial_state" not in doc:
            raise ConfigError("initial_state: missing (a vector of n_x numbers)")
        x0 = _vector("initial_state", doc["initial_state"], n)
        if "state" in cons:
            X = build_set("constraints.state", cons["state"], n)
            if not bool(X.contains(x0, tol=1e-12)):
                raise ConfigError(f"initial_state: expected a point of constraints.state, got "
                                  f"{x0.tolist()}")
    if kind == "unicycle" and "initial_state" in doc:
        raise ConfigError("initial_state: the unicycle starts at the reference plus "
                          "system.start_offset")
    cost = doc.get("cost", {})
    if kind == "unicycle" and cost:
        raise ConfigError("cost: the unicycle's weights are those of Sec. 6.5 (no cost key)")
    if "Q" in cost:
        _spd("cost.Q", cost["Q"], n, semidefinite=True)
    if "R" in cost:
        _spd("cost.R", cost["R"], m)
    if kind == "unicycle" and "horizon" in doc:
        raise ConfigError("horizon: the unicycle controllers take T in their settings")
    _check_controllers(doc, kind, n, m)
    if "title" in doc:
        _check_renderable("title", doc["title"])
    _check_problem_size(doc, Theta, n, m)
    sim = doc["simulation"]
    if sim.get("quick_steps", 1) > sim["steps"]:
        raise ConfigError(f"simulation.quick_steps: expected at most simulation.steps = "
                          f"{sim['steps']}, got {sim['quick_steps']}")


_TUBES = ("elastic_tube", "homothetic_tube", "adaptive_elastic_tube")


def _check_renderable(where: str, text: str) -> None:
    """Refuse text the figures cannot draw: matplotlib reads text with an even number of
    unescaped ``$`` as mathtext, and a malformed formula fails the figure after the run."""
    if "$" not in text:
        return
    from matplotlib import cbook
    from matplotlib.mathtext import MathTextParser

    if not cbook.is_math_text(text):
        return
    try:
        MathTextParser("path").parse(text, dpi=72)
    except ValueError as exc:
        problem = " ".join(str(exc).split()).split(" (at char")[0]
        raise ConfigError(f"{where}: {_shown(text)} is not a formula the figures can draw "
                          f"({problem[:80]}); escape each $ as \\$ for plain text") from None


def _check_problem_size(doc: dict, Theta: Any, n: int, m: int) -> None:
    """Refuse a tube controller whose Lemma 3.2 SDP would exceed the memory limit, from
    the dimensions alone (:func:`ampc.control.tube.design.tube_problem_size`)."""
    if not any(c["type"] in _TUBES for c in doc["controllers"]):
        return
    from ampc._problem_size import check_problem_size
    from ampc.control.tube.design import parameter_polytope, tube_problem_size
    from ampc.errors import ProblemTooLargeError

    N = int(doc.get("horizon", DEFAULT_HORIZON))
    vertices = len(parameter_polytope(Theta).vertices)
    try:
        check_problem_size(tube_problem_size(n, m, N, vertices))
    except (ProblemTooLargeError, ValueError) as exc:
        key = "horizon" if "horizon" in doc and "Lemma 3.2" in str(exc) else "system"
        raise ConfigError(f"{key}: {exc}") from None


def _check_controllers(doc: dict, kind: str, n: int, m: int) -> None:
    labels: set[str] = set()
    N = doc.get("horizon", DEFAULT_HORIZON)
    for i, c in enumerate(doc["controllers"]):
        where = f"controllers[{i}]"
        if kind not in CONTROLLER_TYPES[c["type"]]:
            raise ConfigError(f"{where}.type: {c['type']!r} needs system.kind "
                              f"{' or '.join(CONTROLLER_TYPES[c['type']])}, got {kind}")
        if c["label"] in labels:
            raise ConfigError(f"{where}.label: {c['label']!r} is used twice (labels name the "
                              "result columns)")
        labels.add(c["label"])
        _check_renderable(f"{where}.label", c["label"])
        learns = c["type"] in _DEFAULT_ESTIMATOR and c.get("adaptive", True)
        if "estimator" in c:
            est = c["estimator"]["type"]
            if not learns:
                raise ConfigError(f"{where}.estimator: a {c['type']} controller"
                                  f"{' with adaptive: false' if 'adaptive' in c else ''} "
                                  "uses no estimate")
            if c["type"] not in ESTIMATOR_TYPES[est]:
                feeds = [e for e, types in ESTIMATOR_TYPES.items() if c["type"] in types]
                raise ConfigError(f"{where}.estimator.type: {est!r} cannot feed a {c['type']} "
                                  f"controller (expected {' or '.join(feeds)})")
            dist = doc["uncertainty"].get("disturbance", {"type": "none"})["type"]
            if est == "filtered_rls" and dist != "none":
                raise ConfigError(f"{where}.estimator.type: 'filtered_rls' cannot learn under "
                                  f"the declared disturbance (uncertainty.disturbance is a "
                                  f"{dist}): its set bound (Lemma 3.1) assumes no disturbance, "
                                  "so the set would never shrink; use 'polytopic'")
        if "setpoint" in c or "tracked" in c:
            Cr = (_matrix(f"{where}.tracked", c["tracked"], None, n) if "tracked" in c
                  else np.eye(n))
            if "setpoint" not in c:
                raise ConfigError(f"{where}.tracked: given without setpoint")
            _vector(f"{where}.setpoint", c["setpoint"], Cr.shape[0])
        if c["type"] == "lipschitz_nmpc":
            s = doc["system"]
            if s.get("time", "discrete") != "continuous":
                raise ConfigError(f"{where}.type: lipschitz_nmpc needs system.time: continuous "
                                  "(it integrates xdot = f(x, u) over the sampling period)")
            dist = doc["uncertainty"].get("disturbance", {"type": "none"})["type"]
            if doc["uncertainty"].get("drift", {}).get("rate", 0.0) > 0:
                raise ConfigError(f"{where}.type: lipschitz_nmpc takes a constant parameter "
                                  "(no uncertainty.drift)")
            if dist != "none" and "omega_bar" not in c:
                raise ConfigError(f"{where}.omega_bar: required with an additive disturbance "
                                  "(the sampled bound covers the parameter error only)")
            for key in ("state", "input"):
                if doc.get("constraints", {}).get(key, {}).get("type") != "box":
                    raise ConfigError(f"constraints.{key}: expected a box for lipschitz_nmpc")
            F = expression_rhs_of(s)
            lo = np.asarray(doc["uncertainty"]["parameter_set"]["lower"], dtype=float)
            hi = np.asarray(doc["uncertainty"]["parameter_set"]["upper"], dtype=float)
            f0 = np.asarray(F(np.zeros(n), np.zeros(m), 0.5 * (lo + hi)), dtype=float)
            if np.max(np.abs(f0)) > 1e-9:
                raise ConfigError(f"{where}.type: lipschitz_nmpc regulates to the origin, which "
                                  f"is not an equilibrium of xdot at the centre of the "
                                  f"parameter set (|xdot(0, 0)| = {np.max(np.abs(f0)):.3g})")
        if c["type"] == "nonlinear_mpc" and "theta" in c:
            _vector(f"{where}.theta", c["theta"], _dimensions(doc)[2])
        if c["type"] == "nominal" and "theta" in c:
            theta = _vector(f"{where}.theta", c["theta"], None)
            p = _dimensions(doc)[2]
            if theta.size != p:
                raise ConfigError(f"{where}.theta: expected a vector of {p} finite numbers, "
                                  f"got {_shape_text(c['theta'])}")
        if c["type"] == "self_triggered_minmax":
            H = c.get("H_max", 1)
            if H > max(N - 1, 1):
                raise ConfigError(f"{where}.H_max: expected an integer in [1, horizon - 1] = "
                                  f"[1, {N - 1}], got {H}")
            term = c["terminal"]
            if term.get("design"):
                if set(term) - {"design"}:
                    raise ConfigError(f"{where}.terminal: give either design: true or P, K, "
                                      "S, level")
            else:
                for key in ("P", "K", "level"):
                    if key not in term:
                        raise ConfigError(f"{where}.terminal: missing key {key!r} (or "
                                          "design: true)")
                _spd(f"{where}.terminal.P", term["P"], n)
                _matrix(f"{where}.terminal.K", term["K"], m, n)
                if "S" in term:
                    _spd(f"{where}.terminal.S", term["S"], n)


# --------------------------------------------------------------------------- sweeps


def _split_path(path: str) -> list[str | int]:
    parts: list[str | int] = []
    for part in path.split("."):
        if not part:
            raise ConfigError(f"campaign.sweep: key path {path!r} has an empty part")
        parts.append(int(part) if part.isdigit() else part)
    return parts


def apply_override(document: Mapping[str, Any], path: str, value: Any) -> dict[str, Any]:
    """A copy of ``document`` with the value at the dotted ``path`` replaced.

    ``path`` names an existing key (``system.A0``, ``controllers.0.H_max``) or a key of an
    existing mapping (a setting left at its default).

    Raises
    ------
    ConfigError
        When the path does not lead into the document.
    """
    doc = copy.deepcopy(dict(document))
    parts = _split_path(path)
    node: Any = doc
    for depth, part in enumerate(parts[:-1]):
        shown = ".".join(map(str, parts[: depth + 1]))
        if isinstance(node, list) and isinstance(part, int) and part < len(node):
            node = node[part]
        elif isinstance(node, dict) and part in node:
            node = node[part]
        else:
            raise ConfigError(f"campaign.sweep.{path}: {shown} is not in the configuration")
    last = parts[-1]
    if isinstance(node, list) and isinstance(last, int) and last < len(node):
        node[last] = copy.deepcopy(value)
    elif isinstance(node, dict) and isinstance(last, str):
        node[last] = copy.deepcopy(value)
    else:
        raise ConfigError(f"campaign.sweep.{path}: {path} is not in the configuration")
    return doc


# ------------------------------------------------------------------------- the result


@dataclass(frozen=True)
class UserConfig:
    """A validated configuration.

    Attributes
    ----------
    document
        The configuration as plain JSON data (what the file said; defaults are applied
        where the objects are built).
    source
        The file it was read from (``None`` for a mapping).
    points
        The sweep points: ``(label, document)`` pairs, the base document alone when there
        is no sweep. Each document is validated.
    n_x, n_u, n_theta
        Dimensions of state, input and uncertain parameter.
    """

    document: Mapping[str, Any]
    source: Path | None
    points: tuple[tuple[str, Mapping[str, Any]], ...]
    n_x: int
    n_u: int
    n_theta: int

    @property
    def name(self) -> str:
        """The result folder name (``name`` key)."""
        return str(self.document["name"])

    @property
    def digest(self) -> str:
        """SHA-256 of the canonical JSON of :attr:`document` (a campaign's identity)."""
        text = json.dumps(self.document, sort_keys=True, allow_nan=False)
        return hashlib.sha256(text.encode()).hexdigest()


def _point_label(overrides: Sequence[tuple[str, Any]]) -> str:
    return ", ".join(f"{path.split('.')[-1]}={json.dumps(value)}" for path, value in overrides)


def validate_config(document: Any, source: str | os.PathLike[str] | None = None) -> UserConfig:
    """Validate a configuration mapping (structure, then meaning); a :class:`UserConfig`.

    Raises
    ------
    ConfigError
        Naming the first offending key path and what was expected.
    """
    if not isinstance(document, dict):
        raise ConfigError(f"(top level): expected a mapping of keys, got "
                          f"{type(document).__name__ if document is not None else 'an empty file'}")
    _check_finite(document, [])
    _check_structure(document)
    from ampc.experiments import registry

    if document["name"] in registry.names():
        raise ConfigError(f"name: {document['name']!r} is the name of a registered experiment "
                          "(and of its result folder); choose another name")
    _check_semantics(document)
    n, m, p = _dimensions(document)
    points: list[tuple[str, Mapping[str, Any]]] = [("", copy.deepcopy(document))]
    camp = document.get("campaign", {})
    sweep = camp.get("sweep", {})
    count = math.prod(len(values) for values in sweep.values())
    limit = camp.get("max_sweep_points", MAX_SWEEP_POINTS)
    if count > limit:
        sizes = " x ".join(str(len(values)) for values in sweep.values())
        raise ConfigError(f"campaign.sweep: {count:,} points ({sizes}), above "
                          f"campaign.max_sweep_points = {limit:,} (raise it explicitly for a "
                          "bigger sweep)")
    if "runs" in camp and camp["runs"] * count > camp.get("max_runs", 100_000):
        raise ConfigError(f"campaign.runs: {camp['runs']:,} runs x {count:,} sweep points = "
                          f"{camp['runs'] * count:,} runs, above campaign.max_runs = "
                          f"{camp.get('max_runs', 100_000):,} (raise it explicitly for a "
                          "bigger campaign)")
    if sweep:
        import itertools

        base = {k: v for k, v in document.items() if k != "campaign"}
        points = []
        for combo in itertools.product(*[list(enumerate(values)) for values in sweep.values()]):
            overrides = [(path, value) for path, (_, value) in zip(sweep, combo, strict=True)]
            doc = base
            for path, value in overrides:
                doc = apply_override(doc, path, value)
            where = ", ".join(f"campaign.sweep.{path}[{i}]"
                              for path, (i, _) in zip(sweep, combo, strict=True))
            try:
                _check_finite(doc, [])
                _check_structure(doc)
                _check_semantics(doc)
            except ConfigError as exc:
                raise ConfigError(f"{where}: {exc}") from None
            if doc["name"] != document["name"]:
                raise ConfigError("campaign.sweep.name: the name cannot be swept")
            points.append((_point_label(overrides), doc))
    return UserConfig(document=copy.deepcopy(document),
                      source=None if source is None else Path(source),
                      points=tuple(points), n_x=n, n_u=m, n_theta=p)


def load_config(path: str | os.PathLike[str]) -> UserConfig:
    """Read and validate the configuration file ``path`` (YAML or JSON).

    Raises
    ------
    ConfigError
        For a missing or unreadable file, YAML that is not plain data, or any invalid
        key or value (one line naming the key path).
    """
    path = Path(path)
    return validate_config(_read_document(path), path)
