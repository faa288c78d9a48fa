"""Physics: the robot from URDF (Pinocchio), penalty ground contact, servos, the integrator,
the simulator backends, and the pattern generator that turns gait parameters into targets."""
from importlib import metadata as _metadata

try:   # pyproject.toml's version, as installed
    __version__ = _metadata.version("scope-hexapod")
except _metadata.PackageNotFoundError:   # sources on sys.path without an install
    __version__ = "unknown"

import warnings

# `python -m dynamics.robot` runs a module this package has imported already; that is fine here.
warnings.filterwarnings("ignore", message="'dynamics.robot' found in sys.modules", category=RuntimeWarning)

from .contact import ContactParams
from .cpg import PatternGenerator
from .gaits import RandomSinusoids, tripod_gait
from .robot import MANTIS_URDF, Robot, load_robot
from .urdf import URDFError
from .servo import ServoParams
from .simulator import FRAME, SimulationDiverged, Simulator

__all__ = ["__version__", "ContactParams", "FRAME", "MANTIS_URDF", "PatternGenerator", "Robot", "ServoParams",
           "RandomSinusoids", "SimulationDiverged", "Simulator", "URDFError", "load_robot", "tripod_gait"]
