// viper: the single command-line entry point of VIPER-RL.
#include <cstdio>
#include <functional>
#include <string>
#include <vector>

#include "bench/bench_commands.h"
#include "cli/commands.h"

namespace {

struct Subcommand {
  std::vector<std::string> words;
  const char* summary;
  std::function<int(const viper::cli::Args&)> run;
};

const std::vector<Subcommand>& Subcommands() {
  using namespace viper::cli;
  namespace bench = viper::bench;
  static const auto* const kCommands = new std::vector<Subcommand>{
      {{"env", "stats"}, "split sizes, task and floor-plan statistics", EnvStats},
      {{"env", "play"}, "play a game interactively, saving each frame as PNG", EnvPlay},
      {{"env", "serve"}, "serve environments over gRPC (EnvService)", EnvServe},
      {{"env", "diff"}, "replay ALFWorld engine transcripts through the built-in engine; count differences", EnvDiff},
      {{"env", "export"}, "write built-in generator games as ALFWorld game files", EnvExport},
      {{"env", "scene-stats"}, "scene statistics of the built-in generator or of real ALFWorld game files", EnvSceneStats},
      {{"env", "contact-sheet"}, "write a contact sheet of rendered frames", EnvContactSheet},
      {{"expert"}, "play the rule-based expert; optionally write demonstrations", Expert},
      {{"bench", "env"}, "environment steps/s and frames/s", bench::BenchEnv},
      {{"bench", "alfred"}, "built-in engine vs ALFWorld's own engine on real games: steps/s and ratio", bench::BenchAlfred},
      {{"bench", "scorer"}, "shared-prefix vs naive action scoring: time per step, ratio, tokens/s, RSS", bench::BenchScorer},
      {{"bench", "florence"}, "captions/s of a random Florence-2 of a published shape by batch size", bench::BenchFlorence},
      {{"captioner", "train"}, "train the embedded tiny Florence-2 captioner on household frames", CaptionerTrain},
      {{"captioner", "eval"}, "object-mention precision/recall of a captioner on a split", CaptionerEval},
      {{"captioner", "serve"}, "serve a captioner over gRPC (batching, cache, /metrics)", CaptionerServe},
      {{"caption"}, "print captions for image files", Caption},
      {{"captioner", "probe"}, "diagnostic: spread of image features across frames", CaptionerProbe},
      {{"bench", "captioner"}, "captions/s in-process (batch 1 vs 16) and through the service; cache-hit latency", bench::BenchCaptioner},
      {{"policy", "init"}, "create the embedded tiny policy (Llama architecture, WordLevel tokenizer)", PolicyInit},
      {{"learner", "bc"}, "behavioural cloning on expert demonstrations, best valid_seen epoch kept", LearnerBc},
      {{"learner", "ppo"}, "one PPO learner rank (serves LearnerService on rank 0; resumes by itself)", LearnerPpo},
      {{"learner", "audit"}, "check a run's episode ledger: every acknowledged episode used at most once", LearnerAudit},
      {{"actor"}, "one actor process (envs + captions + local policy + episode outbox)", Actor},
      {{"cluster"}, "run captioner, learner ranks and actors as local processes", Cluster},
      {{"health"}, "call a learner's, captioner's or env service's Health RPC (TLS and token as a client)", Health},
      {{"bench", "system"}, "cluster env steps/s with 1/2/4 actors; Mistral-7B-sized LoRA broadcast to 8 actors", bench::BenchSystem},
      {{"eval"}, "success per task type (the paper's Table 1) for a checkpoint and baselines", Eval},
      {{"curves"}, "learning curves (BC epochs, PPO updates) as one PNG", Curves},
      {{"explain"}, "integrated-gradients explanations of an episode (HTML report) or --eval localisation scores", Explain},
      {{"bench", "intake"}, "1..256 synthetic actors and weight watchers against one learner process", bench::BenchIntake},
      {{"bench", "captioner-load"}, "concurrent clients against a CaptionerService: statuses, latency, RSS", bench::CaptionLoadTest},
  };
  return *kCommands;
}

void PrintUsage() {
  std::fprintf(stderr, "usage: viper <command> [options]   (viper <command> --help for its options)\n\ncommands:\n");
  for (const auto& c : Subcommands()) {
    std::string words;
    for (const auto& w : c.words) words += (words.empty() ? "" : " ") + w;
    std::fprintf(stderr, "  %-20s %s\n", words.c_str(), c.summary);
  }
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> args(argv + 1, argv + argc);
  if (args.empty() || args[0] == "--help" || args[0] == "-h" || args[0] == "help") {
    PrintUsage();
    return args.empty() ? 2 : 0;
  }
  for (const auto& c : Subcommands()) {
    if (args.size() < c.words.size()) continue;
    if (!std::equal(c.words.begin(), c.words.end(), args.begin())) continue;
    return c.run(viper::cli::Args(args.begin() + c.words.size(), args.end()));
  }
  std::string given;
  for (const auto& a : args) {
    if (a.rfind("--", 0) == 0) break;
    given += (given.empty() ? "" : " ") + a;
  }
  std::fprintf(stderr, "viper: unknown command '%s'\n\n", given.c_str());
  PrintUsage();
  return 2;
}
