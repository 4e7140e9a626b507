# cmake -DDIR=<generated folder> -DPREFIX=<expected prefix> -P pd_check_prefix.cmake
# Fails the build with a clear message if the design's prefix differs from
# the one CMake read at configure time.
file(READ "${DIR}/design.json" d)
string(JSON p GET "${d}" prefix)
if(NOT p STREQUAL PREFIX)
  message(FATAL_ERROR "generated prefix ${p} != PYDESIGN_PREFIX ${PREFIX} (re-run cmake, or pass -DPYDESIGN_PREFIX=${p})")
endif()
