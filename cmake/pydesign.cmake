# pydesign_add_observer(): generate an observer from a design file at build
# time and build it as a static library. Included by pydesign's
# CMakeLists.txt, so a firmware project gets it with
#
#   add_subdirectory(third_party/pydesign)          # this repository
#   pydesign_add_observer(fuser_obs SPEC ${CMAKE_CURRENT_SOURCE_DIR}/fuser.toml)
#   target_link_libraries(firmware PRIVATE fuser_obs)
#
# pydesign_add_observer(<target>
#     SPEC <design.toml> | GENERATED_DIR <folder made by `pydesign generate`>
#     [PREFIX <c prefix>]            # default: read from the design file
#     [BACKEND fixed|float32]        # default fixed
#     [COEF_BITS <n>] [STATE_BITS <n>]
#     [SELFTEST <exe name>]          # host builds only (needs a C library)
#     [NO_WERROR])
#
# The library compiles with the project's own flags (the toolchain's -mcpu,
# -mfloat-abi, ...); include directory: the generated folder. Generation
# re-runs when the design file (or pydesign's sources, in a checkout)
# changes; the design file is also a configure dependency, so a changed
# prefix is re-read. Sets <target>_GENERATED_DIR and <target>_PREFIX in the
# caller's scope.
#
# The generator runs as `<python> -I -m pydesign` in the build tree: isolated
# mode puts neither the working directory nor PYTHONPATH on sys.path, so a
# vendored folder named pydesign/ in the parent project cannot shadow the
# installed package.

set(_PYDESIGN_ROOT "${CMAKE_CURRENT_LIST_DIR}/.." CACHE INTERNAL "pydesign source folder")
get_filename_component(_PYDESIGN_ROOT "${_PYDESIGN_ROOT}" ABSOLUTE)
set(_PYDESIGN_ROOT "${_PYDESIGN_ROOT}" CACHE INTERNAL "pydesign source folder")

function(_pydesign_python out)
  if(NOT PYDESIGN_PYTHON)
    if(EXISTS "${_PYDESIGN_ROOT}/.venv/bin/python")
      set(_python "${_PYDESIGN_ROOT}/.venv/bin/python")
    else()
      find_package(Python3 REQUIRED COMPONENTS Interpreter)
      set(_python "${Python3_EXECUTABLE}")
    endif()
    set(PYDESIGN_PYTHON "${_python}" CACHE FILEPATH "Python interpreter with pydesign installed")
  endif()
  get_property(_checked GLOBAL PROPERTY _PYDESIGN_PYTHON_OK)
  if(NOT _checked STREQUAL PYDESIGN_PYTHON)
    execute_process(COMMAND "${PYDESIGN_PYTHON}" -I -c "import pydesign, sys; sys.stdout.write(pydesign.__version__)"
                    WORKING_DIRECTORY "${CMAKE_CURRENT_BINARY_DIR}"
                    RESULT_VARIABLE _rc OUTPUT_VARIABLE _ver ERROR_QUIET)
    if(NOT _rc EQUAL 0)
      message(FATAL_ERROR "pydesign is not installed for ${PYDESIGN_PYTHON}: pip install ${_PYDESIGN_ROOT} "
                          "(or pass -DPYDESIGN_PYTHON=<python with pydesign>)")
    endif()
    message(STATUS "pydesign ${_ver}: ${PYDESIGN_PYTHON}")
    set_property(GLOBAL PROPERTY _PYDESIGN_PYTHON_OK "${PYDESIGN_PYTHON}")
  endif()
  set(${out} "${PYDESIGN_PYTHON}" PARENT_SCOPE)
endfunction()

function(_pydesign_warnings out_warn out_werror)
  if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
    set(${out_warn} -Wall -Wextra -Wpedantic -Wconversion -Wsign-conversion PARENT_SCOPE)
    set(${out_werror} -Werror PARENT_SCOPE)
  elseif(MSVC)
    set(${out_warn} /W4 PARENT_SCOPE)
    set(${out_werror} /WX PARENT_SCOPE)
  endif()
endfunction()

# A bare-metal ARM build without -mcpu/-march compiles for the compiler's
# default (ARMv4T, Thumb-1 with -mthumb) and links silently into a Cortex-M
# firmware: refuse it.
function(_pydesign_check_cpu_flags)
  if(NOT CMAKE_CROSSCOMPILING OR NOT CMAKE_C_COMPILER MATCHES "arm-none-eabi")
    return()
  endif()
  string(TOUPPER "${CMAKE_BUILD_TYPE}" _bt)
  set(_flags "${CMAKE_C_FLAGS} ${CMAKE_C_FLAGS_${_bt}}")
  if(NOT _flags MATCHES "-mcpu=|-march=")
    message(FATAL_ERROR "pydesign: cross-compiling for ARM without -mcpu: pass -DPYDESIGN_CPU=cortex-m4 (or m0plus, "
                        "m3, ...) with cmake/arm-none-eabi.cmake, or put -mcpu in your toolchain's CMAKE_C_FLAGS")
  endif()
endfunction()

function(pydesign_add_observer target)
  cmake_parse_arguments(PARSE_ARGV 1 A "NO_WERROR" "SPEC;GENERATED_DIR;PREFIX;BACKEND;COEF_BITS;STATE_BITS;SELFTEST" "")
  if(A_UNPARSED_ARGUMENTS)
    message(FATAL_ERROR "pydesign_add_observer(${target}): unknown arguments ${A_UNPARSED_ARGUMENTS}")
  endif()
  if((A_SPEC AND A_GENERATED_DIR) OR (NOT A_SPEC AND NOT A_GENERATED_DIR))
    message(FATAL_ERROR "pydesign_add_observer(${target}): give exactly one of SPEC or GENERATED_DIR")
  endif()
  if(NOT A_BACKEND)
    set(A_BACKEND fixed)
  endif()
  if(NOT A_BACKEND MATCHES "^(fixed|float32)$")
    message(FATAL_ERROR "pydesign_add_observer(${target}): BACKEND must be fixed or float32, not ${A_BACKEND}")
  endif()

  if(A_GENERATED_DIR)
    get_filename_component(gen "${A_GENERATED_DIR}" ABSOLUTE)
    file(READ "${gen}/design.json" _design)
    string(JSON _prefix GET "${_design}" prefix)
    if(A_PREFIX AND NOT A_PREFIX STREQUAL _prefix)
      message(FATAL_ERROR "PREFIX ${A_PREFIX} but ${gen} holds prefix ${_prefix}")
    endif()
    set(prefix "${_prefix}")
  else()
    get_filename_component(spec "${A_SPEC}" ABSOLUTE BASE_DIR "${CMAKE_CURRENT_SOURCE_DIR}")
    if(NOT EXISTS "${spec}")
      message(FATAL_ERROR "pydesign_add_observer(${target}): no design file ${spec}")
    endif()
    set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS "${spec}")
    set(prefix "${A_PREFIX}")
    if(NOT prefix)
      # The output names depend on the prefix, which CMake must know at
      # configure time: read `prefix = "..."` from the design file.
      file(STRINGS "${spec}" _line REGEX "^[ \t]*prefix[ \t]*=" LIMIT_COUNT 1)
      if(_line MATCHES "\"([A-Za-z_][A-Za-z0-9_]*)\"")
        set(prefix "${CMAKE_MATCH_1}")
      else()
        set(prefix observer)   # the design file's default ([c] prefix)
      endif()
    endif()
    _pydesign_python(python)
    set(gen "${CMAKE_CURRENT_BINARY_DIR}/${target}_gen")
    set(opts --backend ${A_BACKEND})
    if(A_COEF_BITS)
      list(APPEND opts --coef-bits ${A_COEF_BITS})
    endif()
    if(A_STATE_BITS)
      list(APPEND opts --state-bits ${A_STATE_BITS})
    endif()
    file(GLOB _inputs CONFIGURE_DEPENDS "${_PYDESIGN_ROOT}/pydesign/*.py" "${_PYDESIGN_ROOT}/pydesign/*/*.py"
         "${_PYDESIGN_ROOT}/templates/*.j2" "${_PYDESIGN_ROOT}/c_runtime/*.h")
    set(outputs "${gen}/${prefix}.c" "${gen}/${prefix}.h" "${gen}/design.json")
    if(A_BACKEND STREQUAL "fixed")
      list(APPEND outputs "${gen}/pd_fixed.h" "${gen}/test/${prefix}_selftest.c")
    endif()
    add_custom_command(
      OUTPUT ${outputs}
      COMMAND "${python}" -I -m pydesign generate "${spec}" --out "${gen}" ${opts}
      COMMAND "${CMAKE_COMMAND}" "-DDIR=${gen}" "-DPREFIX=${prefix}"
              -P "${_PYDESIGN_ROOT}/cmake/pd_check_prefix.cmake"
      DEPENDS "${spec}" ${_inputs}
      WORKING_DIRECTORY "${CMAKE_CURRENT_BINARY_DIR}"
      COMMENT "pydesign: generating ${target} from ${spec}"
      VERBATIM)
  endif()

  _pydesign_check_cpu_flags()
  _pydesign_warnings(warn werror)
  if(A_NO_WERROR OR (DEFINED PYDESIGN_WERROR AND NOT PYDESIGN_WERROR))
    set(werror "")
  endif()
  set(sources "${gen}/${prefix}.c" "${gen}/${prefix}.h")
  if(A_BACKEND STREQUAL "fixed")
    list(APPEND sources "${gen}/pd_fixed.h")
  endif()
  add_library(${target} STATIC ${sources})
  target_include_directories(${target} PUBLIC "${gen}")
  target_compile_features(${target} PRIVATE c_std_99)
  target_compile_options(${target} PRIVATE ${warn} ${werror})
  if(A_BACKEND STREQUAL "float32" AND CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
    target_compile_options(${target} PRIVATE -ffp-contract=off)  # bit-exact with the float32 reference
  endif()

  if(A_SELFTEST AND A_BACKEND STREQUAL "fixed")
    if(CMAKE_CROSSCOMPILING)
      message(STATUS "pydesign: ${A_SELFTEST} skipped (host-only self-test; cross-compiling)")
    else()
      add_executable(${A_SELFTEST} "${gen}/test/${prefix}_selftest.c")
      target_link_libraries(${A_SELFTEST} PRIVATE ${target})
      target_compile_options(${A_SELFTEST} PRIVATE ${warn} ${werror})
      add_test(NAME ${A_SELFTEST} COMMAND ${A_SELFTEST})
    endif()
  endif()
  set(${target}_GENERATED_DIR "${gen}" PARENT_SCOPE)
  set(${target}_PREFIX "${prefix}" PARENT_SCOPE)
endfunction()
