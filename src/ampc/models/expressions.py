"""Model equations written as text, parsed by an allow-list into CasADi (nothing evaluated).

Inside:

* :func:`parse_expression` -- one expression of declared names (``"-x1 + mu*(1 -
  x1**2)*x2 + u"``) to a CasADi expression of the given symbols;
* :func:`expression_system` -- an :class:`~ampc.models.AffineNonlinearSystem` (2.13) from
  one expression per state (discrete-time ``x+`` or continuous-time ``xdot``,
  discretised by RK4 or Euler), affine in the uncertain parameters;
* :func:`expression_rhs` -- the right-hand side ``F(x, u, v)`` itself (no affine form);
* :class:`ExpressionError` -- the one error every refused text raises, naming where (the
  key path) and the column.

The text is read by :func:`ast.parse` in ``"eval"`` mode and its tree walked with an
allow-list: numbers, declared names, ``+ - * / **``, unary ``+``/``-``, parentheses and
calls of :data:`FUNCTIONS` by name. Every other node (attribute access, subscripts,
lambdas, comprehensions, keyword arguments, comparisons, strings, ...) is refused; no
Python code of the text is ever executed.
"""

from __future__ import annotations

import ast
import math
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import casadi as ca

from ampc.errors import AmpcError

__all__ = ["FUNCTIONS", "MAX_LENGTH", "ExpressionError", "expression_rhs",
           "expression_system", "parse_expression"]

#: The functions an expression may call, with their number of arguments.
FUNCTIONS: dict[str, tuple[Any, int]] = {
    "sin": (ca.sin, 1), "cos": (ca.cos, 1), "tan": (ca.tan, 1),
    "asin": (ca.asin, 1), "acos": (ca.acos, 1), "atan": (ca.atan, 1),
    "sinh": (ca.sinh, 1), "cosh": (ca.cosh, 1), "tanh": (ca.tanh, 1),
    "exp": (ca.exp, 1), "log": (ca.log, 1), "sqrt": (ca.sqrt, 1), "abs": (ca.fabs, 1),
    "atan2": (ca.atan2, 2),
}
#: Longest expression text accepted (characters).
MAX_LENGTH = 2000

_BINARY = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
_ALLOWED = ("numbers, declared names, + - * / **, unary -, parentheses and the functions "
            + ", ".join(FUNCTIONS))
_WHAT = {ast.Attribute: "attribute access", ast.Subscript: "subscripts", ast.Lambda: "lambdas",
         ast.ListComp: "comprehensions", ast.SetComp: "comprehensions",
         ast.DictComp: "comprehensions", ast.GeneratorExp: "comprehensions",
         ast.Compare: "comparisons", ast.BoolOp: "boolean operators",
         ast.IfExp: "conditional expressions", ast.NamedExpr: "assignments",
         ast.Starred: "starred arguments", ast.JoinedStr: "strings",
         ast.List: "lists", ast.Tuple: "tuples", ast.Dict: "mappings", ast.Set: "sets",
         ast.Await: "await", ast.Yield: "yield", ast.YieldFrom: "yield"}


class ExpressionError(AmpcError, ValueError):
    """A model expression that is refused: one line with the key path and the column.

    Attributes
    ----------
    where
        The key path or argument name of the expression.
    column
        1-based column of the offending part (``None`` when it is the whole text).
    """

    def __init__(self, where: str, column: int | None, reason: str) -> None:
        self.where, self.column, self.reason = where, column, reason
        at = f" column {column}:" if column is not None else ""
        super().__init__(f"{where}:{at} {reason}")


def _node_text(node: ast.AST) -> str:
    if isinstance(node, ast.BinOp):
        return f"operator {type(node.op).__name__}"
    if isinstance(node, ast.UnaryOp):
        return f"unary operator {type(node.op).__name__}"
    return _WHAT.get(type(node), f"{type(node).__name__} expressions")


class _Builder:
    """The allow-list walk: each accepted node to its CasADi expression."""

    def __init__(self, where: str, symbols: Mapping[str, Any]) -> None:
        self.where, self.symbols = where, symbols

    def fail(self, node: ast.AST | None, reason: str) -> ExpressionError:
        column = None if node is None else int(getattr(node, "col_offset", 0)) + 1
        return ExpressionError(self.where, column, reason)

    def build(self, node: ast.AST) -> Any:
        if isinstance(node, ast.Constant):
            value = node.value
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise self.fail(node, f"{type(value).__name__} constant {value!r} is not "
                                "allowed (only real numbers)")
            try:
                number = float(value)
            except OverflowError:
                raise self.fail(node, "number too large") from None
            if not math.isfinite(number):
                raise self.fail(node, "number too large")
            return ca.DM(number)  # arithmetic in CasADi: 1/0 is inf, not a Python error
        if isinstance(node, ast.Name):
            if node.id not in self.symbols:
                declared = ", ".join(self.symbols) or "none"
                raise self.fail(node, f"unknown name {node.id!r} (declared: {declared})")
            return self.symbols[node.id]
        if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            left, right = self.build(node.left), self.build(node.right)
            op = type(node.op)
            if op is ast.Add:
                return left + right
            if op is ast.Sub:
                return left - right
            if op is ast.Mult:
                return left * right
            if op is ast.Div:
                return left / right
            return ca.power(left, right)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
            operand = self.build(node.operand)
            return -operand if isinstance(node.op, ast.USub) else operand
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
                name = node.func.id if isinstance(node.func, ast.Name) else None
                shown = f"{name!r}" if name else "this call"
                raise self.fail(node, f"{shown} is not a function of the model (allowed: "
                                f"{', '.join(FUNCTIONS)})")
            if node.keywords:
                raise self.fail(node, "keyword arguments are not allowed")
            fun, arity = FUNCTIONS[node.func.id]
            if len(node.args) != arity:
                raise self.fail(node, f"{node.func.id} takes {arity} argument(s), got "
                                f"{len(node.args)}")
            return fun(*[self.build(a) for a in node.args])
        raise self.fail(node, f"not allowed here: {_node_text(node)} (allowed: {_ALLOWED})")


def parse_expression(text: Any, symbols: Mapping[str, Any], where: str = "expression") -> Any:
    """The CasADi expression of ``text`` over ``symbols`` (allow-list, nothing evaluated).

    Parameters
    ----------
    text
        The expression, e.g. ``"-x1 + mu*(1 - x1**2)*x2 + u"``.
    symbols
        ``{name: CasADi symbol or number}`` of every name the text may use.
    where
        The key path named in errors (``system.dynamics[1]``).

    Returns
    -------
    casadi.SX or casadi.MX or casadi.DM
        The expression (a ``DM`` for a constant text).

    Raises
    ------
    ExpressionError
        For anything but :data:`FUNCTIONS` calls, numbers, declared names, ``+ - * /
        **``, unary ``+``/``-`` and parentheses; for a syntax error; for text that is
        not a string, empty, or longer than :data:`MAX_LENGTH`. One line, with the
        column (1-based) of the offending part.
    """
    if isinstance(text, bool) or isinstance(text, int | float):
        text = repr(float(text))
    if not isinstance(text, str):
        raise ExpressionError(where, None, f"expected an expression (text), got "
                              f"{type(text).__name__}")
    if not text.strip():
        raise ExpressionError(where, None, "expected an expression, got empty text")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(where, None, f"expression longer than {MAX_LENGTH} characters")
    if "\n" in text or "\r" in text:
        raise ExpressionError(where, None, "expected an expression on one line")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # SyntaxWarning of odd literals: refused below
            tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        column = exc.offset if exc.offset else None
        msg = (exc.msg or "invalid syntax").split("\n")[0]
        raise ExpressionError(where, column, f"syntax error: {msg}") from None
    except (ValueError, RecursionError, MemoryError) as exc:  # null bytes, deep nesting
        raise ExpressionError(where, None, f"cannot read the expression ({type(exc).__name__})"
                              ) from None
    try:
        return _Builder(where, symbols).build(tree.body)
    except RecursionError:
        raise ExpressionError(where, None, "expression nested too deeply") from None


def _check_names(names: Sequence[str], where: str) -> None:
    seen = set()
    for name in names:
        if name in FUNCTIONS:
            raise ExpressionError(where, None, f"{name!r} is a function name; choose another")
        if name in seen:
            raise ExpressionError(where, None, f"{name!r} is declared twice")
        seen.add(name)


def _rhs(
    states: Sequence[str], inputs: Sequence[str], dynamics: Sequence[str],
    parameters: Sequence[str], constants: Mapping[str, float] | None, where: str,
) -> tuple[ca.Function, dict[str, Any]]:
    """``F(x, u, v)`` of the expressions and the symbol table they were parsed with."""
    consts = dict(constants or {})
    base = where.rsplit(".", 1)[0] if "." in where else where
    _check_names([*states, *inputs, *parameters, *consts], base)
    if len(dynamics) != len(states):
        raise ExpressionError(where, None, f"expected {len(states)} expressions (one per "
                              f"state {', '.join(states)}), got {len(dynamics)}")
    n, m, p = len(states), len(inputs), len(parameters)
    x, u, v = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("v", p)
    symbols: dict[str, Any] = {name: x[i] for i, name in enumerate(states)}
    symbols |= {name: u[j] for j, name in enumerate(inputs)}
    symbols |= {name: v[k] for k, name in enumerate(parameters)}
    for name, value in consts.items():
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
                value):
            raise ExpressionError(f"{base}.constants.{name}", None,
                                  f"expected a finite number, got {value!r}")
        symbols[name] = ca.DM(float(value))
    rhs = ca.vertcat(*[ca.SX(parse_expression(e, symbols, f"{where}[{i}]")) for i, e in
                       enumerate(dynamics)])
    return ca.Function("F", [x, u, v], [rhs], ["x", "u", "v"], ["out"]), symbols


def expression_rhs(
    states: Sequence[str],
    inputs: Sequence[str],
    dynamics: Sequence[str],
    *,
    parameters: Sequence[str] = (),
    constants: Mapping[str, float] | None = None,
    where: str = "dynamics",
) -> ca.Function:
    """The CasADi Function ``F(x, u, v)`` of one expression per state, as written.

    No affine form is asked for: this is the right-hand side itself (``xdot`` of a
    continuous-time model, or ``x+``), e.g. for the Lipschitz robust NMPC of Ch.5.

    Raises
    ------
    ExpressionError
        As :func:`expression_system`.
    """
    return _rhs(states, inputs, dynamics, parameters, constants, where)[0]


def expression_system(
    states: Sequence[str],
    inputs: Sequence[str],
    dynamics: Sequence[str],
    *,
    parameters: Sequence[str] = (),
    constants: Mapping[str, float] | None = None,
    outputs: Mapping[str, str] | None = None,
    units: Mapping[str, str] | None = None,
    continuous: bool = False,
    dt: float = 1.0,
    method: str = "rk4",
    substeps: int = 1,
    where: str = "dynamics",
) -> Any:
    """The system (2.13) ``x+ = f(x, u) + g(x, u) v`` of one expression per state.

    Parameters
    ----------
    states, inputs, parameters
        Names of ``x``, ``u`` and the uncertain parameters ``v``.
    dynamics
        One expression per state: ``x_i+`` (discrete time) or ``xdot_i`` (``continuous``).
    constants
        Known numbers by name, substituted into the expressions.
    outputs
        ``{output name: expression of x and u}``, the output map ``y = h(x, u)``.
    units
        ``{name: unit}`` (see :class:`~ampc.models.naming.Variables`).
    continuous, dt, method, substeps
        A continuous-time model is discretised over ``dt`` by ``method`` (``"rk4"`` or
        ``"euler"``, :mod:`ampc.models.discretisation`) with ``substeps`` substeps, the
        input and parameter held over the period.
    where
        Key path of ``dynamics`` in errors (``system.dynamics``).

    Raises
    ------
    ExpressionError
        For a refused expression (key path and column), a wrong number of expressions,
        or a sampled model that is not affine in the parameters (the form (2.13): RK4 of
        an ODE affine in ``v`` is in general polynomial in ``v``).
    """
    from ampc.models.discretisation import discretise_euler, discretise_rk4
    from ampc.models.nonlinear import AffineNonlinearSystem

    base = where.rsplit(".", 1)[0] if "." in where else where
    F, symbols = _rhs(states, inputs, dynamics, parameters, constants, where)
    n, m, p = len(states), len(inputs), len(parameters)
    x, u, v = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("v", p)
    symbols = {k: val for k, val in symbols.items() if isinstance(val, ca.DM)}
    symbols |= {name: x[i] for i, name in enumerate(states)}
    symbols |= {name: u[j] for j, name in enumerate(inputs)}
    if continuous:
        if method not in ("rk4", "euler"):
            raise ExpressionError(f"{base}.discretisation.method", None,
                                  f"expected rk4 or euler, got {method!r}")
        disc = discretise_rk4 if method == "rk4" else discretise_euler
        F = disc(F, dt, substeps)
    nxt = F(x, u, v)
    if p:
        G = ca.jacobian(nxt, v)
        if ca.depends_on(G, v):
            reason = ("the sampled model is not affine in the parameters "
                      f"{', '.join(parameters)}" if continuous else
                      f"the dynamics are not affine in the parameters {', '.join(parameters)}")
            hint = (" (RK4 or Euler substeps multiply them; method: euler with substeps: 1 "
                    "keeps an affine ODE affine)" if continuous else "")
            raise ExpressionError(where, None, f"{reason}{hint}; the model (2.13) is "
                                  "x+ = f(x, u) + g(x, u) v")
        f_expr = ca.substitute(nxt, v, ca.DM.zeros(p))
        g_fun = ca.Function("g", [x, u], [G], ["x", "u"], ["out"])
    else:
        f_expr, g_fun = nxt, None
    f_fun = ca.Function("f", [x, u], [f_expr], ["x", "u"], ["out"])
    h_fun, out_names = None, None
    if outputs:
        out_symbols = {k: s for k, s in symbols.items()
                       if k not in set(parameters)}
        out_names = list(outputs)
        h_expr = ca.vertcat(*[ca.SX(parse_expression(e, out_symbols, f"{base}.outputs.{k}"))
                              for k, e in outputs.items()])
        h_fun = ca.Function("h", [x, u], [h_expr], ["x", "u"], ["out"])
    return AffineNonlinearSystem(
        f_fun, g_fun, n, m, p, state_names=list(states), input_names=list(inputs),
        parameter_names=list(parameters) or None, units=units, h=h_fun,
        output_names=out_names)
