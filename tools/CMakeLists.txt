# The `ssc` command line. Each subcommand is one cmd_<name>.cpp that registers
# itself (see command.h), so adding one needs no edit here.
file(GLOB cmd_srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cmd_*.cpp)
add_executable(ssc main.cpp command.cpp ${cmd_srcs})
target_include_directories(ssc PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_options(ssc PRIVATE ${SSC_WARNINGS})
target_link_libraries(ssc PRIVATE ssc::trainer ssc::engine ssc::formats CLI11::CLI11)
install(TARGETS ssc RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
# CLI11 is a large header included by every cmd_*.cpp: compile it once.
target_precompile_headers(ssc PRIVATE <CLI/CLI.hpp> <string> <vector> <memory>)
