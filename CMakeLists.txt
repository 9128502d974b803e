cmake_minimum_required(VERSION 3.22)
project(viper_rl LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  set(CMAKE_CXX_COMPILER_LAUNCHER ${CCACHE_PROGRAM})
endif()

# Dependencies: Debian 12 packages, and PyTorch's libtorch from the pinned `torch` wheel in .venv
# (scripts/install_deps.sh installs both; cmake/torch.cmake finds the wheel).
find_package(absl REQUIRED)
find_package(Protobuf REQUIRED)
find_package(gRPC REQUIRED)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
find_package(nlohmann_json REQUIRED)
find_package(yaml-cpp REQUIRED)
# Debian's civetweb CMake package also demands the civetweb server binary; use the library only.
find_library(CIVETWEB_LIBRARY civetweb REQUIRED)
find_path(CIVETWEB_INCLUDE_DIR civetweb.h REQUIRED)
add_library(civetweb::civetweb UNKNOWN IMPORTED)
set_target_properties(civetweb::civetweb PROPERTIES IMPORTED_LOCATION ${CIVETWEB_LIBRARY}
  INTERFACE_INCLUDE_DIRECTORIES ${CIVETWEB_INCLUDE_DIR})
find_package(OpenSSL REQUIRED)
find_package(Threads REQUIRED)
find_package(GTest REQUIRED)
include(cmake/torch.cmake)

enable_testing()
include(GoogleTest)
include(cmake/viper_helpers.cmake)

# Modules, lowest layer first (the layering is the README's architecture picture, checked by
# scripts/check_layering.py).
add_subdirectory(common)
add_subdirectory(proto)
add_subdirectory(models)
add_subdirectory(env)
add_subdirectory(protocol)
add_subdirectory(config)
add_subdirectory(captioner_service)
add_subdirectory(learner)
add_subdirectory(agent)
add_subdirectory(actor)
add_subdirectory(explain)
add_subdirectory(supervisor)
add_subdirectory(cli)
add_subdirectory(bench)
add_subdirectory(tests)
