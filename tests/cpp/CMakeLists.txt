find_package(GTest REQUIRED)
find_package(Threads REQUIRED)
include(GoogleTest)

add_executable(diffwam_core_tests
  test_se3.cpp
  test_pose_history.cpp
  test_lifting.cpp
  test_c_api.cpp
  test_reference.cpp
  test_state_propagation.cpp
  test_dense_qp.cpp
  test_transition.cpp
  test_mavlink_setpoint.cpp
)
target_link_libraries(diffwam_core_tests PRIVATE diffwam_core GTest::gtest_main Threads::Threads)
target_compile_options(diffwam_core_tests PRIVATE -Wall -Wextra -Wpedantic)
gtest_discover_tests(diffwam_core_tests)

# A C++ user's view: install into a scratch prefix, then configure, build and run the tiny
# consumer project under tests/consumer with find_package(diffwam_core).
add_test(NAME install_and_find_package
  COMMAND ${CMAKE_COMMAND}
    -DBUILD_DIR=${CMAKE_BINARY_DIR}
    -DCONSUMER_SOURCE_DIR=${PROJECT_SOURCE_DIR}/tests/consumer
    -DWORK_DIR=${CMAKE_BINARY_DIR}/consumer_check
    -P ${PROJECT_SOURCE_DIR}/tests/consumer/check_find_package.cmake)

# The vehicle computer builds the core inside a colcon workspace (package.xml, plain cmake).
find_program(COLCON_EXECUTABLE colcon)
if(COLCON_EXECUTABLE)
  add_test(NAME colcon_build
    COMMAND ${CMAKE_COMMAND}
      -DCOLCON=${COLCON_EXECUTABLE}
      -DSOURCE_DIR=${PROJECT_SOURCE_DIR}
      -DWORK_DIR=${CMAKE_BINARY_DIR}/colcon_check
      -P ${PROJECT_SOURCE_DIR}/tests/consumer/check_colcon_build.cmake)
else()
  message(WARNING "colcon not found: the colcon_build test is not registered "
                  "(tools/setup installs Debian's colcon)")
endif()
