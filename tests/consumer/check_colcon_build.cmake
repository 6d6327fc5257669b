# ctest script: build the core as a package of a colcon workspace (package.xml, build type cmake),
# its own tests off, and check the installed package config is there.
file(REMOVE_RECURSE ${WORK_DIR})
file(MAKE_DIRECTORY ${WORK_DIR})
execute_process(
  COMMAND ${COLCON} --log-base ${WORK_DIR}/log build --paths ${SOURCE_DIR}
    --build-base ${WORK_DIR}/build --install-base ${WORK_DIR}/install
    --event-handlers console_direct+
    --cmake-args -DDIFFWAM_BUILD_TESTS=OFF -DCMAKE_BUILD_TYPE=Release
  WORKING_DIRECTORY ${WORK_DIR}
  RESULT_VARIABLE result)
if(NOT result EQUAL 0)
  message(FATAL_ERROR "colcon build failed (${result})")
endif()
file(GLOB config ${WORK_DIR}/install/diffwam_core/lib*/cmake/diffwam_core/diffwam_coreConfig.cmake)
if(NOT config)
  message(FATAL_ERROR "colcon build did not install diffwam_coreConfig.cmake under ${WORK_DIR}/install")
endif()
message(STATUS "colcon installed ${config}")
