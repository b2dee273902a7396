# ssc_add_library(NAME formats DEPS ...): one library per top-level folder.
# Sources are every .cpp under <folder>/src (a new file needs no CMake edit);
# the public headers live in <folder>/include/ssc.
# -Wno-restrict: GCC 12 false positive on std::string concatenation at -O3 (GCC PR 105329).
set(SSC_WARNINGS -Wall -Wextra -Wpedantic -Wshadow=local -Wno-unknown-pragmas -Wno-restrict)

function(ssc_add_library name)
  cmake_parse_arguments(ARG "" "" "PUBLIC_DEPS;PRIVATE_DEPS" ${ARGN})
  file(GLOB_RECURSE srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
  if(NOT srcs)
    # A room whose code has not landed yet is a header-only interface.
    add_library(ssc_${name} INTERFACE)
    add_library(ssc::${name} ALIAS ssc_${name})
    set_target_properties(ssc_${name} PROPERTIES EXPORT_NAME ${name})
    target_include_directories(ssc_${name} INTERFACE
      $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
    target_link_libraries(ssc_${name} INTERFACE ${ARG_PUBLIC_DEPS})
    install(TARGETS ssc_${name} EXPORT sscTargets)
    return()
  endif()
  add_library(ssc_${name} ${srcs})
  add_library(ssc::${name} ALIAS ssc_${name})
  set_target_properties(ssc_${name} PROPERTIES EXPORT_NAME ${name} OUTPUT_NAME ssc_${name})
  target_include_directories(ssc_${name}
    PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>
    PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
  target_compile_options(ssc_${name} PRIVATE ${SSC_WARNINGS})
  target_link_libraries(ssc_${name} PUBLIC ${ARG_PUBLIC_DEPS} PRIVATE ${ARG_PRIVATE_DEPS})
  install(TARGETS ssc_${name} EXPORT sscTargets
    ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR} LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})
  install(DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR}/include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
endfunction()
