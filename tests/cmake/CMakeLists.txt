# A consumer of an installed tfms3 (make test-install): tests/c/test_core.c built against
# find_package(tfms3), once with the shared and once with the static imported target.
#   cmake -S tests/cmake -B build/cmake-consumer -DCMAKE_PREFIX_PATH=PREFIX -DTFMS3_SOURCE_DIR=$PWD
cmake_minimum_required(VERSION 3.16)
project(tfms3_consumer C)

find_package(tfms3 0.1 CONFIG REQUIRED)
set(TFMS3_SOURCE_DIR "" CACHE PATH "tfms3 checkout (for tests/c/test_core.c and envs/point_mass.h)")

foreach(kind shared static)
  add_executable(test_core_cmake_${kind} "${TFMS3_SOURCE_DIR}/tests/c/test_core.c")
  set_target_properties(test_core_cmake_${kind} PROPERTIES C_STANDARD 11 C_STANDARD_REQUIRED ON)
  target_include_directories(test_core_cmake_${kind} PRIVATE "${TFMS3_SOURCE_DIR}/envs")
  # test_core.c itself calls sin/fabs.
  target_link_libraries(test_core_cmake_${kind} PRIVATE m)
endforeach()
target_link_libraries(test_core_cmake_shared PRIVATE tfms3::tfms3)
target_link_libraries(test_core_cmake_static PRIVATE tfms3::tfms3_static)
