cmake_minimum_required(VERSION 3.22)
project(diffwam_core VERSION 0.1.0 LANGUAGES CXX)

# The real-time core of diffwam-exec: SE(3) math, the pose history, capture-time lifting,
# piecewise-polynomial references, state propagation Phi, the dense QP and the handoff
# transition, and the MAVLink setpoint frame. Python reaches it only through
# include/diffwam/c_api.h (ctypes); C++ users may link it with find_package(diffwam_core).

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(DIFFWAM_BUILD_TESTS "Build the GoogleTest suite and register the ctest tests" ON)
# Portable by default: the vehicle computer is an aarch64 AGX Thor, CI is x86-64.
option(DIFFWAM_NATIVE_ARCH "Compile with -march=native (only for builds that run where they are built)" OFF)
option(DIFFWAM_WERROR "Treat compiler warnings as errors" OFF)
# AddressSanitizer + UndefinedBehaviorSanitizer on the core and its tests, every report fatal; also
# float-cast-overflow (a NaN or huge double converted to an integer), UB that -fsanitize=undefined
# leaves out and that fuzzed inputs provoke. tools/run-tests builds it in build-asan. Not for
# install: a sanitized library needs the sanitizer runtime loaded first (an unsanitized program,
# or Python, must LD_PRELOAD it).
option(DIFFWAM_SANITIZE "Build with -fsanitize=address,undefined (fatal UB reports)" OFF)
if(DIFFWAM_SANITIZE)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
    message(FATAL_ERROR "DIFFWAM_SANITIZE needs GCC or Clang")
  endif()
  set(DIFFWAM_SANITIZER_FLAGS -fsanitize=address,undefined,float-cast-overflow -fno-omit-frame-pointer
      -fno-sanitize-recover=all)
  add_compile_options(${DIFFWAM_SANITIZER_FLAGS})  # every target below: the core and the tests
  add_link_options(${DIFFWAM_SANITIZER_FLAGS})
endif()

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

add_library(diffwam_core SHARED
  cpp/se3.cpp
  cpp/pose_history.cpp
  cpp/lifting.cpp
  cpp/reference.cpp
  cpp/state_propagation.cpp
  cpp/dense_qp.cpp
  cpp/transition.cpp
  cpp/mavlink_setpoint.cpp
  cpp/c_api/status.cpp
  cpp/c_api/se3.cpp
  cpp/c_api/pose_history.cpp
  cpp/c_api/lifting.cpp
  cpp/c_api/reference.cpp
  cpp/c_api/state_propagation.cpp
  cpp/c_api/transition.cpp
  cpp/c_api/mavlink_setpoint.cpp
)
add_library(diffwam::diffwam_core ALIAS diffwam_core)
target_include_directories(diffwam_core PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_include_directories(diffwam_core PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/cpp)  # c_api/abi.hpp
target_link_libraries(diffwam_core PUBLIC Eigen3::Eigen)
target_compile_features(diffwam_core PUBLIC cxx_std_17)
target_compile_definitions(diffwam_core PRIVATE DIFFWAM_VERSION="${PROJECT_VERSION}")
target_compile_options(diffwam_core PRIVATE -Wall -Wextra -Wpedantic
  $<$<BOOL:${DIFFWAM_WERROR}>:-Werror>
  $<$<BOOL:${DIFFWAM_NATIVE_ARCH}>:-march=native>)

if(SKBUILD)
  # Inside a wheel: one plain file next to the Python package, no soname symlinks
  # (wheels cannot hold links). The Python loader finds it at diffwam_exec/lib/.
  install(TARGETS diffwam_core LIBRARY DESTINATION diffwam_exec/lib)
else()
  set_target_properties(diffwam_core PROPERTIES
    VERSION ${PROJECT_VERSION} SOVERSION ${PROJECT_VERSION_MAJOR})
  install(TARGETS diffwam_core EXPORT diffwam_coreTargets
    LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
    ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
    RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR}
    INCLUDES DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  install(DIRECTORY include/diffwam DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  set(DIFFWAM_CMAKE_DIR ${CMAKE_INSTALL_LIBDIR}/cmake/diffwam_core)
  install(EXPORT diffwam_coreTargets NAMESPACE diffwam:: DESTINATION ${DIFFWAM_CMAKE_DIR})
  configure_package_config_file(cmake/diffwam_coreConfig.cmake.in
    ${CMAKE_CURRENT_BINARY_DIR}/diffwam_coreConfig.cmake
    INSTALL_DESTINATION ${DIFFWAM_CMAKE_DIR})
  write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/diffwam_coreConfigVersion.cmake
    COMPATIBILITY SameMajorVersion)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/diffwam_coreConfig.cmake
    ${CMAKE_CURRENT_BINARY_DIR}/diffwam_coreConfigVersion.cmake
    DESTINATION ${DIFFWAM_CMAKE_DIR})
  install(FILES package.xml DESTINATION ${CMAKE_INSTALL_DATADIR}/diffwam_core)
endif()

if(DIFFWAM_BUILD_TESTS AND NOT SKBUILD)
  enable_testing()
  add_subdirectory(tests/cpp)
endif()
