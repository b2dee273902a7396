# Benchmarks: one executable per bench_*.cpp (not run by ctest).
file(GLOB bench_srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bench_*.cpp)
foreach(src ${bench_srcs})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_compile_options(${name} PRIVATE ${SSC_WARNINGS})
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/engine/src ${PROJECT_SOURCE_DIR}/formats/src
                             ${PROJECT_SOURCE_DIR}/trainer/src)
  target_link_libraries(${name} PRIVATE ssc::trainer ssc::engine ssc::formats embree Eigen3::Eigen)
endforeach()
