"""Thesis studies as named experiments, their result files, the report and campaigns.

Inside
------
* :mod:`~ampc.experiments.registry`: :class:`Experiment`, :class:`RunSpec`,
  :class:`ExperimentOutput`, declared parameters (:class:`ExperimentParameters`,
  :func:`parameter`, :class:`ParameterError`), :class:`Claim`, :func:`register`,
  :func:`get`, :func:`names` (re-exported here).
* :mod:`~ampc.experiments.results`: one run's folder (``summary.json``,
  ``trajectories.npz``, figures), written atomically.
* :mod:`~ampc.experiments.report`: ``report.md`` and the self-contained ``report.html``,
  thesis tables against ours, rendered from the blocks of
  :mod:`~ampc.experiments.document` (a small document model with a Markdown and an
  escaping HTML renderer).
* :mod:`~ampc.experiments.campaign`: Monte Carlo campaigns on dask.distributed, recorded
  in SQLite and resumable.
* One module per study (``nominal_linear``, ``ch6_agv``, ...), each registering itself
  when imported; :func:`load_all` imports them all.

Importing this package imports neither the studies nor Dask, so ``ampc list`` and
library users pay only for what they use.
"""

from ampc.experiments.registry import (
    Claim,
    Experiment,
    ExperimentOutput,
    ExperimentParameters,
    ParameterError,
    RunSpec,
    UnknownExperimentError,
    get,
    load_all,
    names,
    parameter,
    register,
)

__all__ = [
    "Claim",
    "Experiment",
    "ExperimentOutput",
    "ExperimentParameters",
    "ParameterError",
    "RunSpec",
    "UnknownExperimentError",
    "get",
    "load_all",
    "names",
    "parameter",
    "register",
]
