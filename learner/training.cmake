# Training on top of the agent (torch): demonstrations, behavioural cloning, PPO, checkpoints.
add_library(viper_learner_training
  ${CMAKE_CURRENT_LIST_DIR}/bc_trainer.cc
  ${CMAKE_CURRENT_LIST_DIR}/demonstrations.cc
)
target_include_directories(viper_learner_training PUBLIC ${PROJECT_SOURCE_DIR} ${OpenCV_INCLUDE_DIRS})
target_link_libraries(viper_learner_training PUBLIC viper_agent viper_common opencv_core opencv_imgcodecs
  opencv_imgproc nlohmann_json::nlohmann_json)
