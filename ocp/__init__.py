"""Generic multiple-shooting optimal control on any model with ``nx, nu, names, f(x, u)``.

Problem description (:class:`Problem`), transcription (:func:`transcribe` with
:class:`MultipleShooting`) and solver (:func:`build_solver` with :class:`SolverOptions`) are
kept apart; each build function returns an immutable object.
"""

from .examples import DoubleIntegrator
from .integrators import make_step
from .problem import Model, Problem
from .result import OcpResult
from .solvers import Solver, SolverOptions, build_solver
from .transcription import MultipleShooting, Transcription, transcribe

__all__ = [
    "DoubleIntegrator",
    "Model",
    "MultipleShooting",
    "OcpResult",
    "Problem",
    "Solver",
    "SolverOptions",
    "Transcription",
    "build_solver",
    "make_step",
    "transcribe",
]
