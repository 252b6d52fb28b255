# The compiled hot path of aprmpc (aprmpc._hotpath): one C++ call per control step of
# RobustAdaptiveMPC, calling Pinocchio and ProxQP from C++. Built by scikit-build-core
# (pyproject.toml); the Python package itself is copied by scikit-build-core, not by CMake.
cmake_minimum_required(VERSION 3.22)  # proxsuiteConfig.cmake asks for 3.22
project(aprmpc_hotpath LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)

# pin, proxsuite, cmeel-eigen, cmeel-boost ... install their headers, libraries and CMake
# configs under <site-packages>/cmeel.prefix of the (build) environment.
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m cmeel cmake
  OUTPUT_VARIABLE CMEEL_PREFIX OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)
string(REPLACE ":" ";" CMEEL_PREFIX "${CMEEL_PREFIX}")
list(PREPEND CMAKE_PREFIX_PATH ${CMEEL_PREFIX})
message(STATUS "cmeel prefix: ${CMEEL_PREFIX}")

find_package(nanobind CONFIG REQUIRED)
find_package(Eigen3 3.4 CONFIG REQUIRED)        # cmeel-eigen (the runtime wheels ship no Eigen)
find_package(pinocchio 4.0 CONFIG REQUIRED)     # needs cmeel-urdfdom-headers
find_package(proxsuite 0.8 CONFIG REQUIRED COMPONENTS proxsuite)  # needs cmeel-cereal
set(_bp "python${Python_VERSION_MAJOR}${Python_VERSION_MINOR}")
find_package(Boost REQUIRED COMPONENTS ${_bp})  # pin's own boost.python (one converter registry)

# NOMINSIZE: without it nanobind compiles these sources with -Os (slower Pinocchio, ProxQP).
# No -march / -mavx2 anywhere: a translation unit that uses Pinocchio types must keep the
# baseline x86-64 alignment of libpinocchio_default.so (a wider SIMD flag segfaults).
option(HOTPATH_NOSTRIP "keep the symbols (profiling)" OFF)
set(_nostrip "")
if(HOTPATH_NOSTRIP)
  set(_nostrip NOSTRIP)
endif()
nanobind_add_module(_hotpath NB_STATIC NOMINSIZE ${_nostrip}
  cpp/module.cpp      # bindings, versions
  cpp/hotpath.cpp     # the step: bookkeeping, bounds, solves, outputs, Python mirrors
  cpp/table.cpp       # the model table from C++: ensure, a row with the tube terms and checks
  cpp/row.cpp         # one model-table row: RNEA, regressor columns, ABA derivatives, ZOH, ...
  cpp/condense.cpp    # condensing by stage recursion, Hessian by block recursion
  cpp/kernels.cpp     # ZOH with the [[0, I], [A_q, A_v]] structure, small dense helpers
  cpp/estimator.cpp   # RLS with variable forgetting, payload / log-Cholesky blocks, bias filter
  cpp/qp.cpp          # ProxQP dense objects (header-only ProxQP: its own TU)
  cpp/plant.cpp       # the plant's RK4 over one sample (the simulator's hot path)
  cpp/observer.cpp    # the state observer's step (control/observer.py)
  cpp/dynamics.cpp    # Pinocchio: RNEA, ABA derivatives, inertias
  cpp/regressor.cpp   # Pinocchio: joint-torque regressor (not instantiated in libpinocchio)
  cpp/pin_bridge.cpp) # boost.python: the pinocchio::Model inside a Python pin.Model
target_link_libraries(_hotpath PRIVATE
  Eigen3::Eigen pinocchio::pinocchio_default proxsuite::proxsuite Boost::${_bp})

# kernels.cpp: GCC's vector extensions in functions cloned for x86-64-v3 / baseline (internal)
set_source_files_properties(cpp/kernels.cpp PROPERTIES COMPILE_OPTIONS "-Wno-psabi")

# the wheels' shared libraries are found next to the installed module
set_target_properties(_hotpath PROPERTIES INSTALL_RPATH "$ORIGIN/../cmeel.prefix/lib")
install(TARGETS _hotpath LIBRARY DESTINATION aprmpc)
