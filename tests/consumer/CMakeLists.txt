# A downstream project that links the installed core the way a C++ user would.
cmake_minimum_required(VERSION 3.22)
project(diffwam_consumer LANGUAGES C CXX)
find_package(diffwam_core 0.1 REQUIRED)
add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE diffwam::diffwam_core)
