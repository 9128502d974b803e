// Plain C++ types of the batched environment API shared by the in-process `LocalEnvBatch` and
// the gRPC `RemoteEnvClient`, so a caller can swap one for the other without touching protos.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "env/env_options.h"
#include "env/game.h"
#include "env/renderer.h"

namespace viper::env {

struct EnvResetItem {
  int slot = 0;
  Split split = Split::kTrain;
  int game_index = 0;
  EnvOptions options;
};

// One game of a split, as ListGames names it.
struct GameInfo {
  std::string name;
  std::string task_type;  // TaskTypeName
};

struct EnvStepItem {
  int slot = 0;
  std::string command;
};

// A rendered frame as it travels: raw bytes instead of cv::Mat, no instance label map.
struct EnvFrame {
  int width = 0;
  int height = 0;
  std::string rgb;  // width * height * 3 bytes, row-major, RGB order
  std::string description;
  std::vector<RenderedEntity> entities;  // box and label as the renderer made them
};

struct EnvObservation {
  int slot = 0;
  std::string text;  // welcome text after a reset, feedback after a step
  std::vector<std::string> admissible_commands;
  double reward = 0;
  bool done = false;
  bool won = false;
  std::string goal;
  std::string task_type;  // TaskTypeName
  std::string game_name;
  int steps = 0;
  bool command_admissible = false;  // after a step: whether the command was admissible
  std::string expert_action;        // the env's expert's next command; empty once done
  std::optional<EnvFrame> frame;    // when the slot renders
};

// The batched Reset/Step API, implemented in-process by LocalEnvBatch and over gRPC by
// RemoteEnvClient. Observations come back in the order of the items. Items name distinct slots;
// a bad item fails the whole call and changes no slot. After any other failure (e.g. a lost
// connection) the state of the named slots is unknown: reset them.
class BatchedEnv {
 public:
  virtual ~BatchedEnv() = default;
  virtual absl::StatusOr<std::vector<EnvObservation>> Reset(
      const std::vector<EnvResetItem>& items) = 0;
  virtual absl::StatusOr<std::vector<EnvObservation>> Step(
      const std::vector<EnvStepItem>& items) = 0;
  // The games of `split` in game_index order (`seed`: the built-in generator's; real game files
  // ignore it).
  virtual absl::StatusOr<std::vector<GameInfo>> ListGames(Split split, uint64_t seed) = 0;
};

}  // namespace viper::env
