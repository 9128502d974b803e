# viper_test(NAME src... LIBS lib...) — one gtest binary per unit, registered with ctest.
#
# Tests of torch-linked units share one precompiled <torch/torch.h> (viper_test_torch_pch): parsing
# torch 2.11's headers costs ~25 s per file, the precompiled header ~2 s.
set(VIPER_TORCH_LINKED_LIBS viper_models viper_agent viper_learner_training viper_actor
    viper_florence_captioner viper_explain viper::torch)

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
    if(NOT TARGET viper_test_torch_pch)
      file(WRITE ${CMAKE_BINARY_DIR}/viper_test_torch_pch.cc "// precompiled-header holder\n")
      add_library(viper_test_torch_pch STATIC ${CMAKE_BINARY_DIR}/viper_test_torch_pch.cc)
      target_link_libraries(viper_test_torch_pch PUBLIC viper::torch GTest::gmock)
      # A precompiled header is only used under the same macros: -pthread (_REENTRANT) for all.
      target_compile_options(viper_test_torch_pch PUBLIC -pthread)
      target_precompile_headers(viper_test_torch_pch PRIVATE <torch/torch.h>)
    endif()
    target_compile_options(${name} PRIVATE -pthread)
    target_precompile_headers(${name} REUSE_FROM viper_test_torch_pch)
  endif()
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60
    PROPERTIES ENVIRONMENT "VIPER_SOURCE_DIR=${PROJECT_SOURCE_DIR}")
endfunction()
