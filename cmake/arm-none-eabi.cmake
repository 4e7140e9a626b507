# CMake toolchain file: arm-none-eabi-gcc (Debian package gcc-arm-none-eabi),
# bare-metal Cortex-M, freestanding C99 (no C library needed by the observer).
#
#   cmake -S . -B build-arm -DCMAKE_TOOLCHAIN_FILE=cmake/arm-none-eabi.cmake -DPYDESIGN_CROSS=ON
#   cmake --build build-arm
#
# builds pd_observer_cortex-m0plus / -m3 / -m4 (soft-float ABI) and, for the
# float32 backend, pd_observer_f32_cortex-m4f (-mfloat-abi=hard
# -mfpu=fpv4-sp-d16); see the PYDESIGN_CROSS section of CMakeLists.txt.
# The flags match pydesign.verify.target.cross_flags (the Python cross-build).
#
# For a firmware project (add_subdirectory + pydesign_add_observer), pick the
# CPU: -DPYDESIGN_CPU=cortex-m4 [-DPYDESIGN_FLOAT_ABI=hard -DPYDESIGN_FPU=fpv4-sp-d16]
# puts -mcpu (and the ABI) into CMAKE_C_FLAGS, so every target -- the
# observer and the firmware -- compiles for it. Without PYDESIGN_CPU (and no
# -mcpu of your own) pydesign_add_observer refuses to build.
set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR arm)

set(PYDESIGN_TOOLCHAIN_PREFIX "arm-none-eabi-" CACHE STRING "prefix of the cross tools")
find_program(CMAKE_C_COMPILER NAMES ${PYDESIGN_TOOLCHAIN_PREFIX}gcc REQUIRED)
find_program(CMAKE_AR NAMES ${PYDESIGN_TOOLCHAIN_PREFIX}ar REQUIRED)
find_program(CMAKE_RANLIB NAMES ${PYDESIGN_TOOLCHAIN_PREFIX}ranlib)
find_program(PYDESIGN_CROSS_NM NAMES ${PYDESIGN_TOOLCHAIN_PREFIX}nm REQUIRED)
find_program(PYDESIGN_CROSS_SIZE NAMES ${PYDESIGN_TOOLCHAIN_PREFIX}size REQUIRED)

# No C library / startup code: test the compiler with a static library.
set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY)

set(PYDESIGN_CPU "" CACHE STRING "Cortex-M CPU for -mcpu (cortex-m0plus, cortex-m3, cortex-m4, ...)")
set(PYDESIGN_FLOAT_ABI "soft" CACHE STRING "-mfloat-abi with PYDESIGN_CPU (soft, softfp, hard)")
set(PYDESIGN_FPU "" CACHE STRING "-mfpu with PYDESIGN_CPU (e.g. fpv4-sp-d16; empty: none)")
# try_compile projects re-read this file: pass the choice on.
list(APPEND CMAKE_TRY_COMPILE_PLATFORM_VARIABLES PYDESIGN_CPU PYDESIGN_FLOAT_ABI PYDESIGN_FPU)

# Common to every CPU; each pd_observer_<cpu> target of PYDESIGN_CROSS adds
# its own -mcpu and ABI.
set(CMAKE_C_FLAGS_INIT "-mthumb -ffreestanding -fno-common -ffunction-sections -fdata-sections")
if(PYDESIGN_CPU)
  string(APPEND CMAKE_C_FLAGS_INIT " -mcpu=${PYDESIGN_CPU} -mfloat-abi=${PYDESIGN_FLOAT_ABI}")
  if(PYDESIGN_FPU)
    string(APPEND CMAKE_C_FLAGS_INIT " -mfpu=${PYDESIGN_FPU}")
  endif()
endif()
set(CMAKE_C_FLAGS_RELEASE_INIT "-O2")

set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
