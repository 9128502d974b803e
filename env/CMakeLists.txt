# The household environment: world catalog, game generation, ALFWorld-grammar state machine,
# renderer, expert. Depends only on common (+ OpenCV for drawing); no torch.
file(READ ${CMAKE_CURRENT_SOURCE_DIR}/data/alfworld_facts.json VIPER_FACTS_JSON)
configure_file(data/facts_embed.cc.in ${CMAKE_CURRENT_BINARY_DIR}/facts_embed.cc @ONLY)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS data/alfworld_facts.json)

add_library(viper_env
  catalog.cc
  env_options.cc
  expert.cc
  game.cc
  household_env.cc
  icons.cc
  renderer.cc
  rollout.cc
  ${CMAKE_CURRENT_BINARY_DIR}/facts_embed.cc
)
target_link_libraries(viper_env PUBLIC viper_common opencv_core opencv_imgproc opencv_imgcodecs
  nlohmann_json::nlohmann_json yaml-cpp)
target_include_directories(viper_env PUBLIC ${OpenCV_INCLUDE_DIRS})

add_subdirectory(alfred)
add_subdirectory(generated)
add_subdirectory(service)
