"""Headless figures (matplotlib, no display needed) shared by every experiment.

Inside
------
* :func:`state_input_figure`: states and inputs of several closed-loop results over time,
  one panel per state and per input, with input bounds.
* :func:`plot_results`: the same panels plus the outputs of one result or several,
  returned as a figure or saved, labelled with the model's names and units.
* :func:`time_series_figure`: any set of labelled curves in one panel.
* :func:`save_figure`: writes a figure as PNG atomically (:func:`ampc._files.atomic_write`) and
  releases it.

Figures are built with :class:`matplotlib.figure.Figure` directly, never through
``pyplot``: no global figure state, no GUI backend, safe in worker processes and threads.
This module depends only on :mod:`ampc.sim.result` and matplotlib, so experiment modules
can build their figure functions on it.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ampc._files import atomic_write_bytes
from ampc.sim.result import SimulationResult

__all__ = ["plain_text", "plot_results", "save_figure", "state_input_figure", "time_series_figure"]

_DPI = 120


def save_figure(fig: Figure, path: str | os.PathLike[str]) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically and return the path.

    The image is rendered in memory first, so an error while drawing leaves no file.
    """
    path = Path(path)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=_DPI)
    return atomic_write_bytes(path, buffer.getvalue())


def plain_text(text: str) -> str:
    """``text`` as matplotlib draws it literally: ``$`` escaped (no mathtext to parse, so
    ``$\\frac{1}{$`` is shown, not an error) and a leading ``_`` kept from hiding the
    entry in a legend (matplotlib skips labels that start with it)."""
    out = str(text).replace("$", r"\$")
    return "\u200b" + out if out.startswith("_") else out


def _labels(labels: Sequence[str] | None, n: int, stem: str) -> list[str]:
    if labels is None:
        return [f"${stem}_{i + 1}$" for i in range(n)]
    if len(labels) != n:
        raise ValueError(f"expected {n} {stem} labels, got {len(labels)}")
    return list(labels)


def _state_input(
    results: Mapping[str, SimulationResult] | SimulationResult,
    state_labels: Sequence[str] | None,
    input_labels: Sequence[str] | None,
    input_bounds: Sequence[tuple[float, float]] | None,
    title: str | None,
    outputs: bool,
) -> Figure:
    if isinstance(results, SimulationResult):
        results = {results.controller: results}
    if not results:
        raise ValueError("state_input_figure needs at least one result")
    first = next(iter(results.values()))
    n_x = first.state.shape[1]
    n_u = first.input.shape[1]
    for name, result in results.items():
        if result.state.shape[1] != n_x or result.input.shape[1] != n_u:
            raise ValueError(f"result {name!r} has other dimensions than {first.controller!r}")
    names = first.names
    s_labels = list(names.state_labels) if state_labels is None else _labels(
        state_labels, n_x, "x")
    u_labels = list(names.input_labels) if input_labels is None else _labels(
        input_labels, n_u, "u")
    if input_bounds is not None and len(input_bounds) != n_u:
        raise ValueError(f"expected {n_u} input bounds, got {len(input_bounds)}")
    n_y = 0
    if outputs and first.output is not None and all(
            r.output is not None and r.output.shape[1] == first.output.shape[1]
            for r in results.values()):
        n_y = first.output.shape[1]

    rows = n_x + n_u + n_y
    fig = Figure(figsize=(7.0, 1.9 * rows + 0.6), layout="constrained")
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for name, result in results.items():
        for i in range(n_x):
            axes[i].plot(result.time, result.state[:, i], marker=".", label=plain_text(name))
        # An input holds over its sampling interval: draw it as a step.
        t_u = np.asarray(result.time)[: result.input.shape[0] + 1]
        for j in range(n_u):
            u = result.input[:, j]
            axes[n_x + j].step(t_u, np.append(u, u[-1:]), where="post",
                               label=plain_text(name))
        Y = result.output
        if Y is not None:
            for i in range(n_y):
                axes[n_x + n_u + i].plot(t_u[:-1], Y[:, i], marker=".", label=plain_text(name))
    for i, label in enumerate(s_labels):
        axes[i].set_ylabel(label)
    for j, label in enumerate(u_labels):
        axes[n_x + j].set_ylabel(label)
        if input_bounds is not None:
            for bound in input_bounds[j]:
                if np.isfinite(bound):
                    axes[n_x + j].axhline(bound, color="k", linestyle="--", linewidth=0.8)
    for i, label in enumerate(names.output_labels[:n_y]):
        axes[n_x + n_u + i].set_ylabel(label)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize="small")
    has_time_unit = "time" in names.units
    axes[-1].set_xlabel(names.time_label if first.dt != 1.0 or has_time_unit else "k")
    if title:
        fig.suptitle(plain_text(title))
    return fig


def state_input_figure(
    results: Mapping[str, SimulationResult],
    path: str | os.PathLike[str],
    state_labels: Sequence[str] | None = None,
    input_labels: Sequence[str] | None = None,
    input_bounds: Sequence[tuple[float, float]] | None = None,
    title: str | None = None,
) -> Path:
    """States and inputs of each result over time, saved as PNG at ``path``.

    Parameters
    ----------
    results
        ``{controller name: result}``; all results must have the same state and input
        dimensions.
    path
        PNG file to write.
    state_labels, input_labels
        One label per state / input component (default: the result's names with their
        units, ``name [unit]``; ``x1..``/``u1..`` for a model without names).
    input_bounds
        ``[(lower, upper), ...]`` per input, drawn as dashed lines (``None``: none).
    title
        Figure title.

    The controller names (legend) and the title are drawn as plain text
    (:func:`plain_text`): they may come from a user's configuration file.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    fig = _state_input(results, state_labels, input_labels, input_bounds, title, False)
    return save_figure(fig, path)


def plot_results(
    results: Mapping[str, SimulationResult] | SimulationResult,
    path: str | os.PathLike[str] | None = None,
    *,
    input_bounds: Sequence[tuple[float, float]] | None = None,
    title: str | None = None,
) -> Figure | Path:
    """States, inputs and outputs of one result (or several, by name) over time.

    One panel per state, input and output (when every result has the output map's
    ``y``), labelled ``name [unit]`` from the model's names, the time axis in the unit
    of ``units["time"]``.

    Parameters
    ----------
    results
        One :class:`~ampc.sim.SimulationResult` or ``{label: result}``.
    path
        PNG file to write; ``None`` returns the :class:`matplotlib.figure.Figure`.
    input_bounds
        ``[(lower, upper), ...]`` per input, drawn dashed.
    title
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure or pathlib.Path
        The figure (``path=None``) or the written path.
    """
    fig = _state_input(results, None, None, input_bounds, title, True)
    return fig if path is None else save_figure(fig, path)


def time_series_figure(
    series: Mapping[str, tuple[np.ndarray, np.ndarray]],
    path: str | os.PathLike[str],
    ylabel: str,
    xlabel: str = "k",
    title: str | None = None,
    hlines: Mapping[str, float] | None = None,
    step: bool = False,
    logy: bool = False,
) -> Path:
    """Labelled curves ``{label: (t, y)}`` in one panel, saved as PNG at ``path``.

    Parameters
    ----------
    series
        Curves by legend label; ``t`` and ``y`` of equal length.
    path
        PNG file to write.
    ylabel, xlabel, title
        Axis labels and title.
    hlines
        Horizontal reference lines ``{label: value}`` (bounds, thesis values).
    step
        Draw piecewise-constant (``where="post"``) curves.
    logy
        Logarithmic vertical axis.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    if not series:
        raise ValueError("time_series_figure needs at least one series")
    fig = Figure(figsize=(7.0, 3.2), layout="constrained")
    ax = fig.subplots()
    for label, (t, y) in series.items():
        t = np.asarray(t, dtype=float)
        y = np.asarray(y, dtype=float)
        if t.shape != y.shape:
            raise ValueError(f"series {label!r}: t has shape {t.shape}, y has {y.shape}")
        if step:
            ax.step(t, y, where="post", label=label)
        else:
            ax.plot(t, y, label=label)
    for label, value in (hlines or {}).items():
        ax.axhline(value, color="k", linestyle="--", linewidth=0.8, label=label)
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    if title:
        ax.set_title(title)
    return save_figure(fig, path)
