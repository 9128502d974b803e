# Training on top of the agent (torch): demonstrations, behavioural cloning, PPO, checkpoints,
# the c10d collective, the run config and the learner process.
add_library(viper_learner_training
  ${CMAKE_CURRENT_LIST_DIR}/bc_trainer.cc
  ${CMAKE_CURRENT_LIST_DIR}/checkpoint.cc
  ${CMAKE_CURRENT_LIST_DIR}/collective.cc
  ${CMAKE_CURRENT_LIST_DIR}/demonstrations.cc
  ${CMAKE_CURRENT_LIST_DIR}/learner_process.cc
  ${CMAKE_CURRENT_LIST_DIR}/metrics_csv.cc
  ${CMAKE_CURRENT_LIST_DIR}/ppo.cc
  ${CMAKE_CURRENT_LIST_DIR}/run_config.cc
)
if(VIPER_WITH_CUDA)
  target_sources(viper_learner_training PRIVATE ${CMAKE_CURRENT_LIST_DIR}/collective_nccl.cc)
endif()
# ProcessGroupGloo.hpp includes Gloo's headers, which the torch wheel does not ship.
set_property(SOURCE ${CMAKE_CURRENT_LIST_DIR}/collective.cc APPEND PROPERTY COMPILE_OPTIONS
  -idirafter ${CMAKE_CURRENT_LIST_DIR}/gloo_api)
set_property(SOURCE ${CMAKE_CURRENT_LIST_DIR}/collective.cc APPEND PROPERTY COMPILE_DEFINITIONS
  USE_C10D_GLOO)
target_include_directories(viper_learner_training PUBLIC ${PROJECT_SOURCE_DIR} ${OpenCV_INCLUDE_DIRS})
target_link_libraries(viper_learner_training PUBLIC viper_agent viper_rl_protocol viper_metrics viper_common
  yaml-cpp opencv_core opencv_imgcodecs opencv_imgproc nlohmann_json::nlohmann_json)

# The actor process (torch): policy + environments + captioning client + learner client.
add_library(viper_actor
  ${PROJECT_SOURCE_DIR}/actor/actor_process.cc
)
target_include_directories(viper_actor PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_actor PUBLIC viper_actor_client viper_learner_training viper_agent viper_captioner_service)
