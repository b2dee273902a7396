# An application embedding ssc, built against an installed ssc:
#   cmake --install build --prefix /tmp/ssc-prefix
#   cmake -S tools/examples -B /tmp/ex -DCMAKE_PREFIX_PATH=/tmp/ssc-prefix && cmake --build /tmp/ex
#   /tmp/ex/ssc_example model.sscm            # C++ API
#   /tmp/ex/ssc_example_c model.sscm          # C API
cmake_minimum_required(VERSION 3.25)
project(ssc_example LANGUAGES C CXX)
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
find_package(ssc REQUIRED)
add_executable(ssc_example example.cpp)
target_link_libraries(ssc_example PRIVATE ssc::engine)
add_executable(ssc_example_c example_c.c)
set_target_properties(ssc_example_c PROPERTIES LINKER_LANGUAGE CXX)
target_link_libraries(ssc_example_c PRIVATE ssc::engine)
