"""Physics: the robot from URDF (Pinocchio), penalty ground contact, servos, the integrator,
the simulator backends, and the pattern generator that turns gait parameters into targets."""
from .contact import ContactParams
from .cpg import PatternGenerator
from .gaits import tripod_gait
from .robot import MANTIS_URDF, Robot, URDFError, load_robot
from .servo import ServoParams
from .simulator import FRAME, SimulationDiverged, Simulator

__all__ = ["ContactParams", "FRAME", "MANTIS_URDF", "PatternGenerator", "Robot", "ServoParams",
           "SimulationDiverged", "Simulator", "URDFError", "load_robot", "tripod_gait"]
