# Training on top of the agent (torch): demonstrations, behavioural cloning, PPO, checkpoints,
# the c10d collective, the metrics CSV and the learner process. service/ is the torch-free
# server side (episode intake, weight publisher, LearnerService).
add_subdirectory(service)
add_library(viper_learner
  bc_trainer.cc
  checkpoint.cc
  collective.cc
  demonstrations.cc
  learner_process.cc
  metrics_csv.cc
  ppo.cc
)
if(VIPER_WITH_CUDA)
  target_sources(viper_learner PRIVATE collective_nccl.cc)
endif()
# ProcessGroupGloo.hpp includes Gloo's headers, which the torch wheel does not ship.
set_property(SOURCE collective.cc APPEND PROPERTY COMPILE_OPTIONS -idirafter ${CMAKE_CURRENT_SOURCE_DIR}/gloo_api)
set_property(SOURCE collective.cc APPEND PROPERTY COMPILE_DEFINITIONS USE_C10D_GLOO)
target_include_directories(viper_learner PUBLIC ${PROJECT_SOURCE_DIR} ${OpenCV_INCLUDE_DIRS})
target_link_libraries(viper_learner PUBLIC viper_agent viper_learner_service viper_protocol viper_config
  viper_common_metrics viper_common yaml-cpp opencv_core opencv_imgcodecs opencv_imgproc
  nlohmann_json::nlohmann_json)
viper_torch_pch(viper_learner)
