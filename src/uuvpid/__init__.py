"""uuvpid: a fast batched 6-DOF underwater-vehicle simulator and a Cross-Entropy-trained adaptive PID.

Reproduces and extends Kohler et al., "PID Tuning using Cross-Entropy Deep Learning: a Lyapunov
Stability Analysis". Conventions: earth NED, body FRD, SNAME order, SI units, batch-first arrays.
"""

from . import dynamics, kinematics, lyapunov
from .closed_loop import simulate_closed_loop
from .simulator import BatchSimulator, Trajectory, simulate_open_loop
from .vehicle import Vehicle, builtin_vehicles, load_vehicle

__version__ = "0.1.0"

__all__ = ["BatchSimulator", "Trajectory", "Vehicle", "builtin_vehicles", "dynamics", "kinematics",
           "load_vehicle", "lyapunov", "simulate_closed_loop", "simulate_open_loop", "__version__"]
