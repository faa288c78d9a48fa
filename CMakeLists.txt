# The native physics backend (dynamics/_native): C++ on the Pinocchio that the `pin` wheel
# installs (headers and CMake config under site-packages/cmeel.prefix), bound with nanobind.
# Built by `pip install` through scikit-build-core (pyproject.toml).
cmake_minimum_required(VERSION 3.18)
project(scope_native LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)
# The wheels' prefixes (pin: Pinocchio, Boost, coal, urdfdom; cmeel-eigen; cmeel-urdfdom-headers):
# every site-packages/cmeel.prefix on this Python's path, the build environment's first. In a
# venv that already holds pin, its Pinocchio may be found there: the same version, as pyproject
# pins it in both places.
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c
          "import sys, pathlib; print(';'.join(str(p / 'cmeel.prefix') for p in map(pathlib.Path, sys.path) if (p / 'cmeel.prefix').is_dir()))"
  OUTPUT_VARIABLE CMEEL_PREFIXES OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)
list(APPEND CMAKE_PREFIX_PATH ${CMEEL_PREFIXES})
find_package(pinocchio REQUIRED)
get_filename_component(PIN_LIB "${pinocchio_DIR}/../.." ABSOLUTE)
find_package(nanobind CONFIG REQUIRED)

# Never -march=native or other flags that change Eigen's vectorisation: the objects must agree
# with the prebuilt libpinocchio on Eigen's data layout (a mismatch segfaults).
nanobind_add_module(_native NB_STATIC NOMINSIZE dynamics/native/physics.cpp)
target_link_libraries(_native PRIVATE pinocchio::pinocchio_default)
# The installed module sits in site-packages/dynamics; Pinocchio's libraries in cmeel.prefix/lib.
set_target_properties(_native PROPERTIES INSTALL_RPATH "$ORIGIN/../cmeel.prefix/lib"
                                         BUILD_RPATH "${PIN_LIB}")
install(TARGETS _native LIBRARY DESTINATION dynamics)
# The Mantis, for installs that do not keep the repository's urdf/ (dynamics/robot.py looks here).
install(FILES urdf/mantis.urdf DESTINATION dynamics/urdf)
