# pydesign's C build. Two uses:
#
# * Top level (this repository): pydesign turns PYDESIGN_SPEC (default
#   examples/fuser.toml) into ${CMAKE_BINARY_DIR}/pd_observer_gen (observer
#   .c/.h, pd_fixed.h, design.json, test/<prefix>_selftest.c), then builds
#   the static library pd_observer and, on the host, the selftest (ctest).
#   -DPYDESIGN_GENERATED_DIR=<folder> uses an already generated folder
#   instead (no Python needed).
# * From a firmware project: add_subdirectory(<this folder>) defines
#   pydesign_add_observer(<target> SPEC <design.toml> ...) (cmake/pydesign.cmake)
#   and builds nothing by itself. The observer compiles with the parent's
#   toolchain flags; cmake/arm-none-eabi.cmake takes -DPYDESIGN_CPU=cortex-m4.
cmake_minimum_required(VERSION 3.19) # string(JSON)
project(pydesign C)

include("${CMAKE_CURRENT_SOURCE_DIR}/cmake/pydesign.cmake")

if(NOT CMAKE_SOURCE_DIR STREQUAL CMAKE_CURRENT_SOURCE_DIR)
  return()   # add_subdirectory(): the parent calls pydesign_add_observer()
endif()

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)

set(PYDESIGN_SPEC "${CMAKE_CURRENT_SOURCE_DIR}/examples/fuser.toml" CACHE FILEPATH "pydesign design file")
set(PYDESIGN_GENERATED_DIR "" CACHE PATH "Use this generated folder instead of running pydesign")
set(PYDESIGN_PREFIX "" CACHE STRING "C prefix of the observer (default: read from the design)")
option(PYDESIGN_WERROR "Treat warnings as errors" ON)
option(PYDESIGN_CROSS "Build the observer for Cortex-M0+/M3/M4 (+ float32 for the M4F)" OFF)

enable_testing()
if(PYDESIGN_CROSS)
  set(CMAKE_C_FLAGS "${CMAKE_C_FLAGS} -mcpu=cortex-m0plus")   # pd_observer itself; each CPU below has its own
endif()
if(PYDESIGN_GENERATED_DIR)
  pydesign_add_observer(pd_observer GENERATED_DIR "${PYDESIGN_GENERATED_DIR}" PREFIX "${PYDESIGN_PREFIX}"
                        SELFTEST observer_selftest)
else()
  pydesign_add_observer(pd_observer SPEC "${PYDESIGN_SPEC}" PREFIX "${PYDESIGN_PREFIX}" SELFTEST observer_selftest)
endif()
set(GEN "${pd_observer_GENERATED_DIR}")
set(PYDESIGN_PREFIX "${pd_observer_PREFIX}")
_pydesign_warnings(_warn _werror)
if(NOT PYDESIGN_WERROR)
  set(_werror "")
endif()

# ---------------------------------------------------------------------------
# Cortex-M cross-build (issue 3). With the toolchain file:
#   cmake -S . -B build-arm -DCMAKE_TOOLCHAIN_FILE=cmake/arm-none-eabi.cmake -DPYDESIGN_CROSS=ON
#   cmake --build build-arm
# builds the observer for each CPU as a static library (pd_observer_<cpu>),
# prints its size and external symbols, and fails if the fixed-point build
# needs a soft-float helper. The float32 backend (pydesign generate
# --backend float32) is built for the Cortex-M4 with FPU; with
# PYDESIGN_GENERATED_DIR, pass its float32 folder as PYDESIGN_GENERATED_DIR_F32.
# The host selftest needs a C library and is not built for the target
# (processor-in-the-loop runs in pydesign.verify.target, emulated).
set(PYDESIGN_GENERATED_DIR_F32 "" CACHE PATH "float32 folder to use instead of running pydesign")
if(PYDESIGN_CROSS)
  if(NOT CMAKE_CROSSCOMPILING OR NOT CMAKE_C_COMPILER_ID STREQUAL "GNU")
    message(FATAL_ERROR "PYDESIGN_CROSS needs -DCMAKE_TOOLCHAIN_FILE=cmake/arm-none-eabi.cmake")
  endif()
  set(_pd_cross_common -std=c99 -O2 -fstack-usage ${_warn} ${_werror})

  foreach(_cpu cortex-m0plus cortex-m3 cortex-m4)
    set(_t pd_observer_${_cpu})
    add_library(${_t} STATIC "${GEN}/${PYDESIGN_PREFIX}.c")
    add_dependencies(${_t} pd_observer)   # generation runs once, in pd_observer
    target_include_directories(${_t} PUBLIC "${GEN}")
    target_compile_options(${_t} PRIVATE -mcpu=${_cpu} -mfloat-abi=soft ${_pd_cross_common})
    add_custom_command(TARGET ${_t} POST_BUILD
      COMMAND "${CMAKE_COMMAND}" "-DNM=${PYDESIGN_CROSS_NM}" "-DSIZE=${PYDESIGN_CROSS_SIZE}"
              "-DLIB=$<TARGET_FILE:${_t}>" -DFIXED=ON -P "${CMAKE_CURRENT_SOURCE_DIR}/cmake/pd_check_externals.cmake"
      VERBATIM)
  endforeach()

  if(PYDESIGN_GENERATED_DIR_F32)
    set(GEN_F32 "${PYDESIGN_GENERATED_DIR_F32}")
  elseif(NOT PYDESIGN_GENERATED_DIR)
    set(GEN_F32 "${CMAKE_BINARY_DIR}/gen_f32")
    add_custom_command(
      OUTPUT "${GEN_F32}/${PYDESIGN_PREFIX}.c" "${GEN_F32}/${PYDESIGN_PREFIX}.h" "${GEN_F32}/design.json"
      COMMAND "${PYDESIGN_PYTHON}" -I -m pydesign generate "${PYDESIGN_SPEC}" --out "${GEN_F32}" --backend float32
      DEPENDS "${PYDESIGN_SPEC}"
      WORKING_DIRECTORY "${CMAKE_CURRENT_BINARY_DIR}"
      COMMENT "pydesign: generating the float32 observer from ${PYDESIGN_SPEC}"
      VERBATIM)
  endif()
  if(GEN_F32)
    set(_t pd_observer_f32_cortex-m4f)
    add_library(${_t} STATIC "${GEN_F32}/${PYDESIGN_PREFIX}.c")
    target_include_directories(${_t} PUBLIC "${GEN_F32}")
    target_compile_options(${_t} PRIVATE -mcpu=cortex-m4 -mfloat-abi=hard -mfpu=fpv4-sp-d16
                           -ffp-contract=off ${_pd_cross_common})
    add_custom_command(TARGET ${_t} POST_BUILD
      COMMAND "${CMAKE_COMMAND}" "-DNM=${PYDESIGN_CROSS_NM}" "-DSIZE=${PYDESIGN_CROSS_SIZE}"
              "-DLIB=$<TARGET_FILE:${_t}>" -DFIXED=OFF -P "${CMAKE_CURRENT_SOURCE_DIR}/cmake/pd_check_externals.cmake"
      VERBATIM)
  endif()
endif()
