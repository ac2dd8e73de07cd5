"""The whitelist expression parser: accepted forms, refused ones, and a fuzz test.

Every refused text raises :class:`ExpressionError` (one line with where and the column);
no input raises anything else, and nothing is evaluated by Python.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ampc.models.discretisation import discretise_rk4
from ampc.models.expressions import (
    FUNCTIONS,
    ExpressionError,
    expression_system,
    parse_expression,
)

X = ca.SX.sym("x", 2)
U = ca.SX.sym("u")
MU = ca.SX.sym("mu")
SYMBOLS = {"x1": X[0], "x2": X[1], "u": U, "mu": MU}


def value(text, x1=0.3, x2=-0.7, u=0.2, mu=1.5):
    expr = parse_expression(text, SYMBOLS)
    f = ca.Function("f", [X, U, MU], [ca.SX(expr)])
    return float(f([x1, x2], u, mu))


@pytest.mark.parametrize("text, expected", [
    ("x2", -0.7),
    ("-x1 + mu*(1 - x1**2)*x2 + u", -0.3 + 1.5 * (1 - 0.09) * -0.7 + 0.2),
    ("sin(x1) * exp(-x2) / 2", np.sin(0.3) * np.exp(0.7) / 2),
    ("atan2(x2, x1) + abs(x2) + sqrt(4) + tanh(u)",
     np.arctan2(-0.7, 0.3) + 0.7 + 2 + np.tanh(0.2)),
    ("+x1 - -x2", 0.3 - 0.7),
    ("2 ** 3 ** 2", 512.0),
    ("1.5e-3 * x1", 1.5e-3 * 0.3),
])
def test_accepted_expressions_build_the_right_function(text, expected):
    assert value(text) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("text, column, match", [
    ("__import__('os')", 1, "'__import__' is not a function"),
    ("x1.real", 1, "attribute access"),
    ("(lambda: 1)()", 1, "not a function"),
    ("lambda: 1", 1, "lambdas"),
    ("[a for a in x1]", 1, "comprehensions"),
    ("x2 + (a for a in x1)", 6, "comprehensions"),
    ("x1[0]", 1, "subscripts"),
    ("x1 + y", 6, "unknown name 'y'"),
    ("sin(x1, x2)", 1, "takes 1 argument"),
    ("exp(x=1)", 1, "keyword arguments"),
    ("x1 < 2", 1, "comparisons"),
    ("'text'", 1, "str constant"),
    ("True", 1, "bool constant"),
    ("1j * x1", 1, "complex constant"),
    ("x1 // 2", 1, "FloorDiv"),
    ("x1 @ x2", 1, "MatMult"),
    ("not x1", 1, "Not"),
    ("1e999", 1, "number too large"),
])
def test_refused_expressions_name_where_and_the_column(text, column, match):
    with pytest.raises(ExpressionError, match=match) as info:
        parse_expression(text, SYMBOLS, where="system.dynamics[1]")
    message = str(info.value)
    assert message.startswith(f"system.dynamics[1]: column {column}:")
    assert "\n" not in message and info.value.column == column


@pytest.mark.parametrize("text", ["", "   ", "x1 +", "x1\nx2", "(" * 300 + "1" + ")" * 300,
                                  "-" * 5000 + "1", 3 * [1], None, "x1\x00"])
def test_malformed_text_is_one_expression_error(text):
    with pytest.raises(ExpressionError) as info:
        parse_expression(text, SYMBOLS, where="k")
    assert "\n" not in str(info.value) and str(info.value).startswith("k:")


_ALPHABET = st.sampled_from(list("x12u mu()+-*/.,[]'\"_:=<>!@#%^&|~`{};\\eE0jn\t")
                            + ["**", "sin", "lambda", "__import__", "for", "in", "if", "os",
                               "getattr", "x1", "x2", "1e999", "atan2"])


@settings(max_examples=400, deadline=None)
@given(st.one_of(st.text(max_size=80), st.lists(_ALPHABET, max_size=40).map("".join)))
def test_fuzz_no_input_raises_anything_but_the_parser_error(text):
    try:
        expr = parse_expression(text, SYMBOLS)
    except ExpressionError as exc:
        assert "\n" not in str(exc)
    else:
        assert isinstance(expr, ca.SX | ca.DM)


def test_function_list_is_documented_in_errors():
    with pytest.raises(ExpressionError) as info:
        parse_expression("erf(x1)", SYMBOLS)
    assert all(name in str(info.value) for name in FUNCTIONS)


# ---------------------------------------------------------------- systems of expressions

VDP = ["x2", "-x1 + mu*(1 - x1**2)*x2 + u"]


def test_continuous_van_der_pol_is_discretised_by_rk4():
    sys = expression_system(["x1", "x2"], ["u"], VDP, constants={"mu": 1.0},
                            continuous=True, dt=0.1, substeps=2, outputs={"y": "x1"},
                            units={"x1": "m"})

    def vdp(x, u):
        return ca.vertcat(x[1], -x[0] + (1 - x[0] ** 2) * x[1] + u)

    ref = discretise_rk4(vdp, 0.1, 2, sizes=(2, 1))
    x0, u0 = np.array([1.2, -0.4]), np.array([0.3])
    np.testing.assert_allclose(sys.step(x0, u0), np.asarray(ref(x0, u0)).ravel(), rtol=1e-14)
    assert sys.variables.states == ("x1", "x2") and sys.variables.outputs == ("y",)
    np.testing.assert_allclose(sys.output(x0, u0), [1.2])


def test_discrete_parameters_give_the_affine_form():
    sys = expression_system(["x1", "x2"], ["u"], ["x1 + 0.1*x2", "x2 + 0.1*(theta*sin(x1) + u)"],
                            parameters=["theta"])
    x0, u0 = np.array([0.5, 0.1]), np.array([0.2])
    np.testing.assert_allclose(sys.eval_g(x0, u0), [[0.0], [0.1 * np.sin(0.5)]])
    np.testing.assert_allclose(sys.step(x0, u0, [2.0]),
                               [0.51, 0.1 + 0.1 * (2 * np.sin(0.5) + 0.2)])


def test_non_affine_parameters_are_refused_with_the_reason():
    with pytest.raises(ExpressionError, match="not affine in the parameters theta"):
        expression_system(["x1"], ["u"], ["theta**2 * x1 + u"], parameters=["theta"])
    with pytest.raises(ExpressionError, match="method: euler with substeps: 1"):
        expression_system(["x1", "x2"], ["u"], VDP, parameters=["mu"], continuous=True,
                          dt=0.1)
    sys = expression_system(["x1", "x2"], ["u"], VDP, parameters=["mu"], continuous=True,
                            dt=0.1, method="euler")
    assert sys.n_v == 1


def test_wrong_count_and_clashing_names_are_refused():
    with pytest.raises(ExpressionError, match="expected 2 expressions"):
        expression_system(["x1", "x2"], ["u"], ["x2"], where="system.dynamics")
    with pytest.raises(ExpressionError, match="function name"):
        expression_system(["sin"], ["u"], ["u"])
    with pytest.raises(ExpressionError, match="declared twice"):
        expression_system(["a"], ["a"], ["a"])
