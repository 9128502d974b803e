viper_test(catalog_test SRCS catalog_test.cc LIBS viper_env)
viper_test(game_test SRCS game_test.cc LIBS viper_env)
viper_test(household_env_test SRCS household_env_test.cc LIBS viper_env)
viper_test(renderer_test SRCS renderer_test.cc LIBS viper_env)
viper_test(expert_test SRCS expert_test.cc LIBS viper_env)
viper_test(env_options_test SRCS env_options_test.cc LIBS viper_env)
viper_test(env_service_test SRCS env_service_test.cc LIBS viper_env_service)
viper_test(alfred_test SRCS alfred_test.cc LIBS viper_env_alfred)
viper_test(generated_games_test SRCS generated_games_test.cc LIBS viper_env_service viper_env_generated)
# ALFWorld's own engine (the engine venv install_deps.sh makes) on the real game files beside the
# repository (../shared/alfworld); ~2 min.
add_test(NAME alfworld_service_test
  COMMAND ${PROJECT_SOURCE_DIR}/.venv-alfworld/bin/python ${CMAKE_CURRENT_SOURCE_DIR}/alfworld_service_test.py
          $<TARGET_FILE:viper> ${PROJECT_SOURCE_DIR}/../shared/alfworld)
set_tests_properties(alfworld_service_test PROPERTIES TIMEOUT 600)
# The differential test against ALFWorld's own engine on a sample of the real games; ~3 min.
add_test(NAME alfworld_diff_test
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/alfworld_diff_test.sh $<TARGET_FILE:viper>
          ${PROJECT_SOURCE_DIR}/.venv-alfworld/bin/python ${PROJECT_SOURCE_DIR} ${PROJECT_SOURCE_DIR}/../shared/alfworld)
set_tests_properties(alfworld_diff_test PROPERTIES TIMEOUT 900)
# The same differential test on games of the built-in generator exported in ALFWorld's format; ~2 min.
add_test(NAME alfworld_export_diff_test
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/alfworld_export_diff_test.sh $<TARGET_FILE:viper>
          ${PROJECT_SOURCE_DIR}/.venv-alfworld/bin/python ${PROJECT_SOURCE_DIR} ${PROJECT_SOURCE_DIR}/../shared/alfworld)
set_tests_properties(alfworld_export_diff_test PROPERTIES TIMEOUT 900)
