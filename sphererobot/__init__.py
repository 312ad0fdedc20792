"""sphererobot: a spherical robot rolled by four cable-driven masses on tetrahedral rails.

The model (equations of motion as CasADi Functions), its simulation and its drawing.
"""

from .model import RollingConsistencyWarning, SphereRobot
from .params import RobotParams
from .simulation import SimulationResult, simulate

__all__ = ["RobotParams", "RollingConsistencyWarning", "SimulationResult", "SphereRobot",
           "simulate"]
__version__ = "0.1.0"
