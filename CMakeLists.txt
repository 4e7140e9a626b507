# Builds the generated observer: pydesign turns the design file into
# ${CMAKE_BINARY_DIR}/gen (observer .c/.h, pd_fixed.h, design.json,
# test/<prefix>_selftest.c), then the static library pd_observer and the
# selftest (ctest). -DPYDESIGN_GENERATED_DIR=<folder> uses an already
# generated folder instead (no Python needed, e.g. in a firmware tree).
cmake_minimum_required(VERSION 3.19) # string(JSON)
project(pydesign C)

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)

set(PYDESIGN_SPEC "${CMAKE_SOURCE_DIR}/examples/fuser.toml" CACHE FILEPATH "pydesign design file")
set(PYDESIGN_GENERATED_DIR "" CACHE PATH "Use this generated folder instead of running pydesign")
set(PYDESIGN_PREFIX "" CACHE STRING "C prefix of the observer (default: read from the design)")
option(PYDESIGN_WERROR "Treat warnings as errors" ON)

if(PYDESIGN_GENERATED_DIR)
  set(GEN "${PYDESIGN_GENERATED_DIR}")
  file(READ "${GEN}/design.json" _design)
  string(JSON _prefix GET "${_design}" prefix)
  if(PYDESIGN_PREFIX AND NOT PYDESIGN_PREFIX STREQUAL _prefix)
    message(FATAL_ERROR "PYDESIGN_PREFIX=${PYDESIGN_PREFIX} but ${GEN} holds prefix ${_prefix}")
  endif()
  set(PYDESIGN_PREFIX "${_prefix}")
else()
  if(NOT PYDESIGN_PYTHON)
    if(EXISTS "${CMAKE_SOURCE_DIR}/.venv/bin/python")
      set(_python "${CMAKE_SOURCE_DIR}/.venv/bin/python")
    else()
      find_package(Python3 REQUIRED COMPONENTS Interpreter)
      set(_python "${Python3_EXECUTABLE}")
    endif()
    set(PYDESIGN_PYTHON "${_python}" CACHE FILEPATH "Python interpreter with pydesign installed")
  endif()
  if(NOT PYDESIGN_PREFIX)
    # The output names depend on the prefix, which CMake must know at
    # configure time: read `prefix = "..."` from the design file.
    file(STRINGS "${PYDESIGN_SPEC}" _line REGEX "^[ \t]*prefix[ \t]*=" LIMIT_COUNT 1)
    if(NOT _line MATCHES "\"([A-Za-z_][A-Za-z0-9_]*)\"")
      message(FATAL_ERROR "no prefix = \"...\" in ${PYDESIGN_SPEC}; pass -DPYDESIGN_PREFIX=<prefix>")
    endif()
    set(PYDESIGN_PREFIX "${CMAKE_MATCH_1}")
  endif()
  set(GEN "${CMAKE_BINARY_DIR}/gen")
  file(GLOB _pydesign_inputs CONFIGURE_DEPENDS
       "${CMAKE_SOURCE_DIR}/pydesign/*.py" "${CMAKE_SOURCE_DIR}/pydesign/*/*.py" "${CMAKE_SOURCE_DIR}/templates/*.j2"
       "${CMAKE_SOURCE_DIR}/c_runtime/*.h")
  # Fails the build with a clear message if the design's prefix differs.
  file(WRITE "${CMAKE_BINARY_DIR}/pydesign_check_prefix.cmake"
       "file(READ \"\${DIR}/design.json\" d)\n"
       "string(JSON p GET \"\${d}\" prefix)\n"
       "if(NOT p STREQUAL PREFIX)\n"
       "  message(FATAL_ERROR \"generated prefix \${p} != PYDESIGN_PREFIX \${PREFIX}\")\n"
       "endif()\n")
  add_custom_command(
    OUTPUT "${GEN}/${PYDESIGN_PREFIX}.c" "${GEN}/${PYDESIGN_PREFIX}.h" "${GEN}/pd_fixed.h"
           "${GEN}/design.json" "${GEN}/test/${PYDESIGN_PREFIX}_selftest.c"
    COMMAND "${PYDESIGN_PYTHON}" -m pydesign generate "${PYDESIGN_SPEC}" --out "${GEN}"
    COMMAND "${CMAKE_COMMAND}" "-DDIR=${GEN}" "-DPREFIX=${PYDESIGN_PREFIX}"
            -P "${CMAKE_BINARY_DIR}/pydesign_check_prefix.cmake"
    DEPENDS "${PYDESIGN_SPEC}" ${_pydesign_inputs}
    WORKING_DIRECTORY "${CMAKE_SOURCE_DIR}"
    COMMENT "pydesign: generating the observer from ${PYDESIGN_SPEC}"
    VERBATIM)
endif()

if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  set(_warn -Wall -Wextra -Wpedantic -Wconversion -Wsign-conversion)
  set(_werror -Werror)
elseif(MSVC)
  set(_warn /W4)
  set(_werror /WX)
endif()
if(NOT PYDESIGN_WERROR)
  set(_werror "")
endif()

add_library(pd_observer STATIC "${GEN}/${PYDESIGN_PREFIX}.c" "${GEN}/${PYDESIGN_PREFIX}.h" "${GEN}/pd_fixed.h")
target_include_directories(pd_observer PUBLIC "${GEN}")
target_compile_options(pd_observer PRIVATE ${_warn} ${_werror})

add_executable(observer_selftest "${GEN}/test/${PYDESIGN_PREFIX}_selftest.c")
target_link_libraries(observer_selftest PRIVATE pd_observer)
target_compile_options(observer_selftest PRIVATE ${_warn} ${_werror})

enable_testing()
add_test(NAME observer_selftest COMMAND observer_selftest)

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
option(PYDESIGN_CROSS "Build the observer for Cortex-M0+/M3/M4 (+ float32 for the M4F)" OFF)
set(PYDESIGN_GENERATED_DIR_F32 "" CACHE PATH "float32 folder to use instead of running pydesign")
if(PYDESIGN_CROSS)
  if(NOT CMAKE_CROSSCOMPILING OR NOT CMAKE_C_COMPILER_ID STREQUAL "GNU")
    message(FATAL_ERROR "PYDESIGN_CROSS needs -DCMAKE_TOOLCHAIN_FILE=cmake/arm-none-eabi.cmake")
  endif()
  set_target_properties(observer_selftest PROPERTIES EXCLUDE_FROM_ALL TRUE)
  set_tests_properties(observer_selftest PROPERTIES DISABLED TRUE)
  set(_pd_cross_common -std=c99 -O2 -fstack-usage ${_warn} ${_werror})

  foreach(_cpu cortex-m0plus cortex-m3 cortex-m4)
    set(_t pd_observer_${_cpu})
    add_library(${_t} STATIC "${GEN}/${PYDESIGN_PREFIX}.c")
    add_dependencies(${_t} pd_observer)   # generation runs once, in pd_observer
    target_include_directories(${_t} PUBLIC "${GEN}")
    target_compile_options(${_t} PRIVATE -mcpu=${_cpu} -mfloat-abi=soft ${_pd_cross_common})
    add_custom_command(TARGET ${_t} POST_BUILD
      COMMAND "${CMAKE_COMMAND}" "-DNM=${PYDESIGN_CROSS_NM}" "-DSIZE=${PYDESIGN_CROSS_SIZE}"
              "-DLIB=$<TARGET_FILE:${_t}>" -DFIXED=ON -P "${CMAKE_SOURCE_DIR}/cmake/pd_check_externals.cmake"
      VERBATIM)
  endforeach()

  if(PYDESIGN_GENERATED_DIR_F32)
    set(GEN_F32 "${PYDESIGN_GENERATED_DIR_F32}")
  elseif(NOT PYDESIGN_GENERATED_DIR)
    set(GEN_F32 "${CMAKE_BINARY_DIR}/gen_f32")
    add_custom_command(
      OUTPUT "${GEN_F32}/${PYDESIGN_PREFIX}.c" "${GEN_F32}/${PYDESIGN_PREFIX}.h" "${GEN_F32}/design.json"
      COMMAND "${PYDESIGN_PYTHON}" -m pydesign generate "${PYDESIGN_SPEC}" --out "${GEN_F32}" --backend float32
      DEPENDS "${PYDESIGN_SPEC}" ${_pydesign_inputs}
      WORKING_DIRECTORY "${CMAKE_SOURCE_DIR}"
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
              "-DLIB=$<TARGET_FILE:${_t}>" -DFIXED=OFF -P "${CMAKE_SOURCE_DIR}/cmake/pd_check_externals.cmake"
      VERBATIM)
  endif()
endif()
