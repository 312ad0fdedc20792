"""The real-time iteration of a least-squares MPC with control bounds as generated C.

Issue 12: the whole iteration, from (measured state, references, parameters, previous
iterate) to (controls, new iterate), is one C function: the model parts are CasADi-generated
(step and its Jacobians by the chain rule, Gauss-Newton cost blocks), the condensing into a
dense QP in the N*nu controls (x_0 eliminated), its primal active-set solver and the
expansion of the states are hand-written (``rti.c``, fixed sizes, no allocation).
"""

from .controller import STATUS, CondensedRtiController, CondensedRtiOptions
from .export import ControllerExport, export_controller
from .model import ModelFunctions, supported

__all__ = ["STATUS", "CondensedRtiController", "CondensedRtiOptions", "ControllerExport",
           "ModelFunctions", "export_controller", "supported"]
