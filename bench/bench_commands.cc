#include <chrono>
#include <iostream>

#include "absl/strings/str_format.h"
#include "bench/bench_commands.h"
#include "common/random.h"
#include "env/game.h"
#include "env/household_env.h"
#include "env/renderer.h"
#include "nlohmann/json.hpp"

namespace viper::bench {

using nlohmann::json;

namespace {

struct RandomAgentRun {
  long steps = 0;
  double seconds = 0;
};

// A uniform-random agent over the admissible commands; resets to the next game when done.
RandomAgentRun RunRandomAgent(const std::vector<env::Game>& games, const env::EnvOptions& options,
                              const env::Renderer* renderer, long steps) {
  env::HouseholdEnv household(options);
  Rng rng(7);
  size_t next_game = 0;
  household.Reset(games[next_game++ % games.size()]);
  size_t checksum = 0;
  const auto start = std::chrono::steady_clock::now();
  for (long i = 0; i < steps; ++i) {
    if (household.done()) household.Reset(games[next_game++ % games.size()]);
    const auto& commands = household.AdmissibleCommands();
    const env::StepResult r = household.Step(commands[rng.Uniform(commands.size())]);
    checksum += r.observation->size();
    if (renderer != nullptr) {
      const env::Frame frame = renderer->Render(household);
      checksum += frame.rgb.data[frame.rgb.total() / 2];
    }
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  if (checksum == 0) std::cerr << "";  // keeps the work observable to the optimiser
  return {steps, seconds};
}

}  // namespace

int BenchEnv(const Args& args) {
  ArgParser p("bench env", "Single-thread environment speed with a random agent over admissible commands: "
                           "steps/s without rendering and frames/s with rendering (every step rendered).");
  p.AddInt("steps", 200000, "steps for the text-only measurement");
  p.AddInt("frames", 5000, "steps for each rendering measurement");
  p.AddBool("json", "print JSON");
  AddEnvFlags(p);
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  auto options = EnvOptionsFromFlags(p);
  if (!options.ok()) return Fail(options.status());
  if (p.GetInt("steps") < 1 || p.GetInt("frames") < 1) return Fail(absl::InvalidArgumentError("--steps and --frames must be >= 1"));
  auto set = env::GameSet::Create(env::Split::kTrain, options->seed);
  if (!set.ok()) return Fail(set.status());
  std::vector<env::Game> games;
  for (int i = 0; i < 64; ++i) {
    auto g = set->Generate(i);
    if (!g.ok()) return Fail(g.status());
    games.push_back(*g);
  }
  const RandomAgentRun text = RunRandomAgent(games, *options, nullptr, p.GetInt("steps"));
  env::Renderer r300(300), r96(96);
  const RandomAgentRun frames300 = RunRandomAgent(games, *options, &r300, p.GetInt("frames"));
  const RandomAgentRun frames96 = RunRandomAgent(games, *options, &r96, p.GetInt("frames"));
  // Game generation alone (what a reset costs when games are not pre-generated).
  const auto gen_start = std::chrono::steady_clock::now();
  const int gen_n = 2000;
  for (int i = 0; i < gen_n; ++i) (void)set->Generate(i);
  const double gen_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - gen_start).count();

  json out = {{"threads", 1},
              {"steps_per_s_no_render", text.steps / text.seconds},
              {"frames_per_s_300", frames300.steps / frames300.seconds},
              {"frames_per_s_96", frames96.steps / frames96.seconds},
              {"games_generated_per_s", gen_n / gen_s},
              {"steps_measured", text.steps},
              {"frames_measured", frames300.steps}};
  if (p.GetBool("json")) {
    std::cout << out.dump(1) << "\n";
    return 0;
  }
  std::cout << absl::StrFormat("steps/s (no rendering): %.0f\nframes/s at 300x300:   %.0f\nframes/s at 96x96:     %.0f\n"
                               "games generated/s:     %.0f\n",
                               out["steps_per_s_no_render"].get<double>(), out["frames_per_s_300"].get<double>(),
                               out["frames_per_s_96"].get<double>(), out["games_generated_per_s"].get<double>());
  return 0;
}

}  // namespace viper::bench
