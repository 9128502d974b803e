# PyTorch's own libtorch, from the `torch` wheel in the project's Python venv (scripts/install_deps.sh
# makes `.venv`; -DVIPER_PYTHON=/path/to/python picks another). Defines the target `viper::torch`
# (sets TORCH_LIBRARIES to it) and VIPER_WITH_CUDA (0/1) as a compile definition on it.
#
# VIPER_CUDA=AUTO (default) builds the CUDA paths (libtorch_cuda, c10d's NCCL backend) when the wheel
# has CUDA and the CUDA toolkit is installed; without the toolkit (a laptop, a CPU-only node) it
# links only the CPU libraries, which run anywhere. ON demands CUDA, OFF never uses it.
set(VIPER_PYTHON "${PROJECT_SOURCE_DIR}/.venv/bin/python" CACHE FILEPATH
    "Python whose `torch` package supplies libtorch")
set(VIPER_CUDA AUTO CACHE STRING "Build the CUDA paths: AUTO, ON or OFF")
set_property(CACHE VIPER_CUDA PROPERTY STRINGS AUTO ON OFF)

if(NOT EXISTS "${VIPER_PYTHON}")
  message(FATAL_ERROR "no Python at ${VIPER_PYTHON}: run scripts/install_deps.sh (it makes .venv with "
                      "the pinned torch), or pass -DVIPER_PYTHON=/path/to/python")
endif()
execute_process(
  COMMAND "${VIPER_PYTHON}" -c
          "import os, torch; print(os.path.dirname(torch.__file__)); print(torch.__version__); print(torch.version.cuda or '')"
  OUTPUT_VARIABLE _viper_torch_info RESULT_VARIABLE _viper_torch_rc ERROR_VARIABLE _viper_torch_err
  OUTPUT_STRIP_TRAILING_WHITESPACE)
if(NOT _viper_torch_rc EQUAL 0)
  message(FATAL_ERROR "${VIPER_PYTHON} cannot import torch: ${_viper_torch_err}")
endif()
string(REPLACE "\n" ";" _viper_torch_info "${_viper_torch_info}")
list(GET _viper_torch_info 0 VIPER_TORCH_ROOT)
list(GET _viper_torch_info 1 VIPER_TORCH_VERSION)
list(LENGTH _viper_torch_info _n)
set(VIPER_TORCH_CUDA_VERSION "")
if(_n GREATER 2)
  list(GET _viper_torch_info 2 VIPER_TORCH_CUDA_VERSION)
endif()

set(_viper_use_cuda OFF)
if(NOT VIPER_CUDA STREQUAL "OFF" AND VIPER_TORCH_CUDA_VERSION)
  find_package(CUDAToolkit QUIET)
  if(CUDAToolkit_FOUND)
    set(_viper_use_cuda ON)
  endif()
endif()
if(VIPER_CUDA STREQUAL "ON" AND NOT _viper_use_cuda)
  message(FATAL_ERROR "VIPER_CUDA=ON, but torch ${VIPER_TORCH_VERSION} has CUDA "
                      "'${VIPER_TORCH_CUDA_VERSION}' and the CUDA toolkit was not found")
endif()

# The wheel's include folder also carries protobuf 3.13 headers (for caffe2), while gRPC here uses
# Debian's protobuf: torch's folders are searched after the system's (-idirafter) so that
# <google/protobuf/...> is always Debian's. Nothing else in them shadows a system header.
# ("SHELL:" keeps CMake from de-duplicating the repeated -idirafter.)
set(_viper_torch_includes "SHELL:-idirafter ${VIPER_TORCH_ROOT}/include"
    "SHELL:-idirafter ${VIPER_TORCH_ROOT}/include/torch/csrc/api/include")
add_library(viper_torch INTERFACE)
add_library(viper::torch ALIAS viper_torch)
target_compile_options(viper_torch INTERFACE ${_viper_torch_includes})
# The manylinux wheels export their own copies of std::filesystem (and other newer libstdc++
# symbols) from libtorch.so / libtorch_cpu.so. Listed first, the system libstdc++ precedes them in
# the symbol lookup order, so our calls bind to it: through libtorch's copy,
# std::filesystem::remove_all jumped to address 0 here.
target_link_libraries(viper_torch INTERFACE "-Wl,--push-state,--no-as-needed" stdc++
                      "-Wl,--pop-state")
target_compile_features(viper_torch INTERFACE cxx_std_17)

if(_viper_use_cuda)
  # torch's own CMake config: torch_cpu + torch_cuda (linked --no-as-needed, so the CUDA backend
  # registers itself), c10_cuda and the CUDA runtime.
  list(APPEND CMAKE_PREFIX_PATH "${VIPER_TORCH_ROOT}/share/cmake")
  find_package(Torch REQUIRED)
  foreach(t torch torch_cpu torch_cuda c10 c10_cuda)
    if(TARGET ${t})
      set_property(TARGET ${t} PROPERTY INTERFACE_INCLUDE_DIRECTORIES "")
    endif()
  endforeach()
  # c10d's NCCL backend (ProcessGroupNCCL, inside libtorch_cuda) and the wheel's own NCCL.
  find_path(VIPER_NCCL_INCLUDE_DIR nccl.h REQUIRED
            HINTS "${VIPER_TORCH_ROOT}/../nvidia/nccl/include" "${CUDAToolkit_INCLUDE_DIRS}")
  target_include_directories(viper_torch SYSTEM INTERFACE ${CUDAToolkit_INCLUDE_DIRS})
  target_compile_options(viper_torch INTERFACE "SHELL:-idirafter ${VIPER_NCCL_INCLUDE_DIR}")
  target_link_libraries(viper_torch INTERFACE ${TORCH_LIBRARIES})
  target_compile_definitions(viper_torch INTERFACE VIPER_WITH_CUDA=1 USE_C10D_NCCL)
else()
  # The CPU libraries only; any torch wheel (CUDA or not) has them and they need no toolkit.
  foreach(lib c10 torch_cpu)
    find_library(VIPER_TORCH_${lib} ${lib} PATHS "${VIPER_TORCH_ROOT}/lib" NO_DEFAULT_PATH REQUIRED)
  endforeach()
  target_link_libraries(viper_torch INTERFACE "-Wl,--no-as-needed" ${VIPER_TORCH_torch_cpu}
                        "-Wl,--as-needed" ${VIPER_TORCH_c10})
  target_compile_definitions(viper_torch INTERFACE VIPER_WITH_CUDA=0)
endif()
# The wheels are built with the C++11 ABI (as Debian is): assert it rather than assume it.
target_compile_definitions(viper_torch INTERFACE _GLIBCXX_USE_CXX11_ABI=1)
set(TORCH_LIBRARIES viper::torch)
set(VIPER_WITH_CUDA ${_viper_use_cuda})
message(STATUS "VIPER-RL: torch ${VIPER_TORCH_VERSION} from ${VIPER_TORCH_ROOT}, CUDA paths ${_viper_use_cuda}")
