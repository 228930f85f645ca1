"""System identification from flight logs.

Read a log (:func:`load_log`), fit parameters to it (:func:`identify`, each
log alone and together with :func:`identify_each`), judge parameter sets on
flights (:func:`evaluate`), compute a flight that determines what a log could
not (:func:`design`), find a damaged propeller (:func:`diagnose`), draw parameter
sets from an identified estimate to fly its uncertainty (:func:`parameter_samples`), and make
synthetic flights with the imperfections of real vehicles
(:func:`replica`, :func:`excitation_flight`).

Modules: :mod:`~quadjax.sysid.logs` (readers, :class:`FlightLog`),
:mod:`~quadjax.sysid.identification` (windows, residuals, the fit and its
report), :mod:`~quadjax.sysid.least_squares` (weighted Gauss-Newton /
Levenberg-Marquardt and covariances), :mod:`~quadjax.sysid.equation_error`
(the regression cross-check), :mod:`~quadjax.sysid.consistency`,
:mod:`~quadjax.sysid.evaluation` (with :mod:`~quadjax.sysid.param_sets`, the sets it compares),
:mod:`~quadjax.sysid.experiment_design`,
:mod:`~quadjax.sysid.diagnosis`, :mod:`~quadjax.sysid.selection`, :mod:`~quadjax.sysid.sampling`, :mod:`~quadjax.sysid.synthetic`.
"""

from quadjax.sysid import (
    consistency,
    diagnosis,
    equation_error,
    evaluation,
    experiment_design,
    identification,
    least_squares,
    logs,
    param_sets,
    sampling,
    selection,
    synthetic,
)
from quadjax.sysid.consistency import ConsistencyReport, identify_each
from quadjax.sysid.diagnosis import Diagnosis, diagnose
from quadjax.sysid.evaluation import EvaluationReport, evaluate
from quadjax.sysid.experiment_design import Design, Limits, design
from quadjax.sysid.identification import DEFAULT_FIT, FITTABLE, IdentificationReport, identify
from quadjax.sysid.logs import FlightLog, LogError, LogWarning, describe_variables, from_channels, load_log
from quadjax.sysid.param_sets import ParamSet, load_param_set
from quadjax.sysid.sampling import Draw, parameter_samples
from quadjax.sysid.selection import select_terms
from quadjax.sysid.synthetic import Imperfections, SensorNoise, excitation_flight, replica

__all__ = [
    "DEFAULT_FIT",
    "FITTABLE",
    "ConsistencyReport",
    "Design",
    "Diagnosis",
    "Draw",
    "EvaluationReport",
    "FlightLog",
    "IdentificationReport",
    "Imperfections",
    "Limits",
    "LogError",
    "LogWarning",
    "ParamSet",
    "SensorNoise",
    "consistency",
    "describe_variables",
    "design",
    "diagnose",
    "diagnosis",
    "equation_error",
    "evaluate",
    "evaluation",
    "excitation_flight",
    "experiment_design",
    "from_channels",
    "identification",
    "identify",
    "identify_each",
    "least_squares",
    "load_log",
    "load_param_set",
    "logs",
    "param_sets",
    "parameter_samples",
    "replica",
    "sampling",
    "select_terms",
    "selection",
    "synthetic",
]
