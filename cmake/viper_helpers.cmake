# viper_test(NAME src... LIBS lib...) — one gtest binary per unit, registered with ctest.
#
set(VIPER_TORCH_LINKED_LIBS viper_models viper_models_core viper_models_lm viper_models_florence2
    viper_models_generation viper_models_attribution viper_config viper_agent viper_learner viper_actor
    viper_captioner_service_florence viper_captioner_service_training viper_explain viper_bench viper::torch)

# The one precompiled <torch/torch.h> of the build, for libraries and tests alike: parsing torch
# 2.11's headers costs ~25 s per file, loading the precompiled header ~2 s. A precompiled header
# is only used under the same macros: -pthread (_REENTRANT) for every user.
function(viper_torch_pch target)
  if(NOT TARGET viper_torch_pch)
    file(WRITE ${CMAKE_BINARY_DIR}/viper_torch_pch.cc "// precompiled-header holder\n")
    add_library(viper_torch_pch STATIC ${CMAKE_BINARY_DIR}/viper_torch_pch.cc)
    target_link_libraries(viper_torch_pch PUBLIC viper::torch)
    target_compile_options(viper_torch_pch PUBLIC -pthread)
    target_precompile_headers(viper_torch_pch PRIVATE <torch/torch.h>)
  endif()
  target_compile_options(${target} PRIVATE -pthread)
  target_precompile_headers(${target} REUSE_FROM viper_torch_pch)
endfunction()

function(viper_test name)
  cmake_parse_arguments(ARG "" "" "SRCS;LIBS" ${ARGN})
  add_executable(${name} ${ARG_SRCS})
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} GTest::gmock GTest::gtest_main)
  set(uses_torch FALSE)
  foreach(lib ${ARG_LIBS})
    if(lib IN_LIST VIPER_TORCH_LINKED_LIBS)
      set(uses_torch TRUE)
    endif()
  endforeach()
  if(uses_torch)
    viper_torch_pch(${name})
  endif()
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60
    PROPERTIES ENVIRONMENT "VIPER_SOURCE_DIR=${PROJECT_SOURCE_DIR}")
endfunction()
