# The flow_docking node as an ament package. The node is a Rust binary: this builds it with
#   cargo build --release --manifest-path <repo>/Cargo.toml --target-dir <repo>/target
# (exactly the README's `cargo build --release`, so after one the build here is a no-op) and
# installs lib/flow_docking/flow_docking, share/flow_docking/config/flow_docking.yaml and
# share/flow_docking/launch/dock.launch.py.
#
# Cache variables (colcon build --cmake-args -DNAME=value):
#   FLOW_DOCKING_REPO        repository root holding Cargo.toml; default: found upward from this
#                            file (symlinks resolved, so a workspace may symlink this package)
#   FLOW_DOCKING_CARGO       the cargo command (default: $CARGO, else cargo on PATH or in
#                            ~/.cargo/bin); may be a list, e.g. "cargo;+1.89"
#   FLOW_DOCKING_CARGO_ARGS  extra arguments after `build --release ...`, e.g. "--features;humble"
#                            (a different feature set rebuilds the binary in the same target dir)
#   FLOW_DOCKING_TARGET_DIR  cargo's --target-dir (default <repo>/target)
cmake_minimum_required(VERSION 3.8...3.31)
project(flow_docking NONE)

find_package(ament_cmake REQUIRED)

# --- the repository
set(FLOW_DOCKING_REPO "$ENV{FLOW_DOCKING_REPO}" CACHE PATH "flow_docking repository root (holds Cargo.toml)")
if(NOT FLOW_DOCKING_REPO)
  get_filename_component(_dir "${CMAKE_CURRENT_LIST_DIR}" REALPATH)
  while(TRUE)
    if(EXISTS "${_dir}/Cargo.toml")
      file(STRINGS "${_dir}/Cargo.toml" _name REGEX "^name = \"flow_docking\"")
      if(_name)
        set(FLOW_DOCKING_REPO "${_dir}" CACHE PATH "flow_docking repository root (holds Cargo.toml)" FORCE)
        break()
      endif()
    endif()
    get_filename_component(_up "${_dir}" DIRECTORY)
    if(_up STREQUAL _dir)
      message(FATAL_ERROR
        "flow_docking: no Cargo.toml of package flow_docking above ${CMAKE_CURRENT_LIST_DIR}; "
        "pass -DFLOW_DOCKING_REPO=/path/to/flow_docking (or symlink this package into the workspace instead of copying it)")
    endif()
    set(_dir "${_up}")
  endwhile()
endif()
if(NOT EXISTS "${FLOW_DOCKING_REPO}/Cargo.toml")
  message(FATAL_ERROR "flow_docking: FLOW_DOCKING_REPO=${FLOW_DOCKING_REPO} has no Cargo.toml")
endif()

# --- cargo
if(NOT DEFINED FLOW_DOCKING_CARGO)
  if(DEFINED ENV{CARGO})
    set(_cargo "$ENV{CARGO}")
  else()
    find_program(_cargo_found cargo PATHS "$ENV{HOME}/.cargo/bin")
    set(_cargo "${_cargo_found}")
  endif()
  if(NOT _cargo)
    message(FATAL_ERROR "flow_docking: cargo not found (install a Rust toolchain, or pass -DFLOW_DOCKING_CARGO=/path/to/cargo)")
  endif()
  set(FLOW_DOCKING_CARGO "${_cargo}" CACHE STRING "cargo command (a list: program and leading arguments)")
endif()
set(FLOW_DOCKING_CARGO_ARGS "" CACHE STRING "extra arguments of cargo build (a list)")
set(FLOW_DOCKING_TARGET_DIR "${FLOW_DOCKING_REPO}/target" CACHE PATH "cargo --target-dir")
set(_binary "${FLOW_DOCKING_TARGET_DIR}/release/flow_docking")
message(STATUS "flow_docking: repo ${FLOW_DOCKING_REPO}, cargo ${FLOW_DOCKING_CARGO}, binary ${_binary}")

# Always run: cargo decides what is out of date (and is a no-op after `cargo build --release`).
add_custom_target(flow_docking_cargo_build ALL
  COMMAND ${FLOW_DOCKING_CARGO} build --release
          --manifest-path "${FLOW_DOCKING_REPO}/Cargo.toml"
          --target-dir "${FLOW_DOCKING_TARGET_DIR}"
          ${FLOW_DOCKING_CARGO_ARGS}
  WORKING_DIRECTORY "${FLOW_DOCKING_REPO}"
  COMMENT "cargo build --release (flow_docking)"
  USES_TERMINAL
  VERBATIM)

install(PROGRAMS "${_binary}" DESTINATION lib/${PROJECT_NAME})
install(FILES "${FLOW_DOCKING_REPO}/config/flow_docking.yaml" DESTINATION share/${PROJECT_NAME}/config)
install(FILES launch/dock.launch.py DESTINATION share/${PROJECT_NAME}/launch)

ament_package()
