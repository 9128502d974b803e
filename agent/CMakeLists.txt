# The VIPER agent shared by actors, the learner and evaluation: the prompt, the policy (LM +
# LoRA + value head over the admissible actions), perception (captions or the text oracle), the
# batched episode runner and the Table-1 evaluation.
add_library(viper_agent
  describer.cc
  episode_runner.cc
  evaluation.cc
  policy.cc
  prompt.cc
  tiny_policy.cc
  weights.cc
)
target_include_directories(viper_agent PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_agent PUBLIC viper_models viper_protocol viper_env viper_env_service
  viper_captioner_service viper_common nlohmann_json::nlohmann_json)
viper_torch_pch(viper_agent)
