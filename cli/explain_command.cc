// `viper explain`: plays an episode with a policy checkpoint reading the captioner, explains every
// decision (integrated gradients action -> words -> pixels, masks, boxes, verdicts) and writes a
// self-contained HTML report with JSON; `--eval` scores localisation over many steps instead.
#include <torch/torch.h>

#include <iostream>
#include <memory>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/time/clock.h"
#include "agent/policy.h"
#include "captioner_service/florence/florence_captioner.h"
#include "cli/commands.h"
#include "explain/explainer.h"
#include "explain/report/report.h"
#include "nlohmann/json.hpp"

namespace viper::cli {

namespace {

constexpr char kExplainSummary[] =
    "Plays one game greedily and explains each decision: integrated gradients from the chosen "
    "action to the caption's words and from the key concepts to the pixels, watershed masks and "
    "boxes, and a perception / reasoning verdict; writes DIR/report.html and DIR/report.json. "
    "With --eval, plays games until --min-steps decisions and prints pointing-game accuracy and "
    "box IoU against the renderer's truth, next to the baseline image gradient of the action "
    "without the text step.";

void AddExplainFlags(ArgParser& p) {
  p.AddString("checkpoint", "",
              "policy checkpoint folder (adapter + value head, and the base or its path)");
  p.AddString("base", "", "base policy folder, overriding the one the checkpoint names");
  p.AddString("captioner", "runs/captioner", "captioner folder (Hugging Face Florence-2 layout)");
  p.AddString("split", "valid_unseen", "train, valid_seen or valid_unseen");
  p.AddInt("game", 0, "game index in the split (the first game with --eval)");
  p.AddString(
      "out", "",
      "report folder (default runs/explain/<split>-<game>; with --eval, reports of the first "
      "--reports games go under it)");
  p.AddInt("ig-steps", 50, "integrated-gradients steps");
  p.AddString("ig-method", "gausslegendre",
              "gausslegendre, riemann_left, riemann_right, riemann_middle, riemann_trapezoid");
  p.AddInt("ig-batch", 25, "scaled inputs per forward/backward pass");
  p.AddInt("concepts", 2, "key concepts localised per step");
  p.AddString("concept", "",
              "localise this caption phrase (e.g. apple) wherever a caption has it, instead of the "
              "strongest concepts");
  p.AddDouble("smooth-sigma", explain::LocaliseOptions().smooth_sigma,
              "Gaussian blur of the heatmap before thresholding (frame pixels)");
  p.AddDouble("foreground-quantile", explain::LocaliseOptions().foreground_quantile,
              "heatmap quantile above which pixels may seed a region");
  p.AddBool("no-baseline", "skip the baseline image gradient of the action");
  p.AddInt("max-steps", 0, "stop an episode after this many decisions (0 = the episode cap)");
  p.AddBool("eval", "score localisation over many steps instead of writing one report");
  p.AddInt("min-steps", 200, "--eval: decisions to explain at least");
  p.AddInt("reports", 0, "--eval: also write the reports of the first N games under --out");
  AddThreadsFlag(p);
  p.AddBool("json", "print JSON");
  AddEnvFlags(p);
}

// The flags that must parse or be in range, checked before the slow model loading.
struct CheckedFlags {
  env::EnvOptions env;
  env::Split split = env::Split::kTrain;
  models::IgMethod method = models::IgMethod::kGaussLegendre;
};

absl::StatusOr<CheckedFlags> CheckFlags(const ArgParser& p) {
  auto env_options = EnvOptionsFromFlags(p);
  if (!env_options.ok()) return env_options.status();
  auto split = env::ParseSplit(p.GetString("split"));
  if (!split.ok()) return split.status();
  auto method = models::ParseIgMethod(p.GetString("ig-method"));
  if (!method.ok()) return method.status();
  if (p.GetString("checkpoint").empty()) {
    return absl::InvalidArgumentError("--checkpoint is required");
  }
  if (p.GetInt("ig-steps") < 1) return absl::InvalidArgumentError("--ig-steps must be >= 1");
  return CheckedFlags{*env_options, *split, *method};
}

// Owned for the whole command; the explainer borrows both.
struct LoadedModels {
  std::unique_ptr<agent::Policy> policy;
  std::unique_ptr<captioner_service::FlorenceCaptioner> captioner;
};

absl::StatusOr<LoadedModels> LoadModels(const ArgParser& p) {
  auto policy = agent::LoadPolicyCheckpoint(p.GetString("checkpoint"), p.GetString("base"));
  if (!policy.ok()) return policy.status();
  auto captioner = captioner_service::FlorenceCaptioner::Load(p.GetString("captioner"));
  if (!captioner.ok()) return captioner.status();
  return LoadedModels{std::move(*policy), std::move(*captioner)};
}

explain::ExplainOptions ExplainOptionsFromFlags(const ArgParser& p, const CheckedFlags& flags) {
  explain::ExplainOptions o;
  o.ig.n_steps = static_cast<int>(p.GetInt("ig-steps"));
  o.ig.method = flags.method;
  o.ig.internal_batch_size = static_cast<int>(p.GetInt("ig-batch"));
  o.key_concepts = static_cast<int>(p.GetInt("concepts"));
  o.concept_phrase = p.GetString("concept");
  o.baseline = !p.GetBool("no-baseline");
  o.localise.smooth_sigma = p.GetDouble("smooth-sigma");
  o.localise.foreground_quantile = p.GetDouble("foreground-quantile");
  o.env = flags.env;
  o.max_steps = static_cast<int>(p.GetInt("max-steps"));
  // Progress goes to stderr; --json alone keeps quiet, --eval always reports (it runs long).
  if (!p.GetBool("json") || p.GetBool("eval")) {
    o.progress = [](const std::string& s) { std::cerr << s << std::endl; };
  }
  return o;
}

// The default command: one game's report, then its outcome and verdict counts.
int ExplainOneGame(const ArgParser& p, explain::Explainer& explainer, env::Split split) {
  const int game = static_cast<int>(p.GetInt("game"));
  const std::string split_name(env::SplitName(split));
  auto episode = explainer.Explain(split, game);
  if (!episode.ok()) return Fail(episode.status());
  episode->policy = p.GetString("checkpoint");
  const std::string out = p.GetString("out").empty()
                              ? absl::StrCat("runs/explain/", split_name, "-", game)
                              : p.GetString("out");
  if (absl::Status s = explain::WriteReport(*episode, out); !s.ok()) return Fail(s);
  const explain::ExplainScores scores = explain::ScoreExplanations({*episode});
  if (p.GetBool("json")) {
    nlohmann::json j = scores.ToJson();
    j["report"] = out + "/report.html";
    std::cout << j.dump(1) << std::endl;
  } else {
    std::cout << absl::StrFormat(
        "explain: %s game %d \"%s\": %s in %d steps; %d perception and %d reasoning errors; "
        "report %s/report.html\n",
        split_name, game, episode->goal, episode->won ? "won" : "lost", episode->steps.size(),
        scores.perception_errors, scores.reasoning_errors, out);
  }
  return 0;
}

// --eval: explains games from --game on until --min-steps decisions, writing the reports of the
// first --reports games; each game's progress goes to stderr.
absl::StatusOr<std::vector<explain::ExplainedEpisode>> ExplainGamesForEval(
    const ArgParser& p, explain::Explainer& explainer, env::Split split, absl::Time start) {
  const int first_game = static_cast<int>(p.GetInt("game"));
  const std::string split_name(env::SplitName(split));
  std::vector<explain::ExplainedEpisode> episodes;
  int steps = 0;
  const int reports = static_cast<int>(p.GetInt("reports"));
  const std::string out = p.GetString("out").empty() ? "runs/explain/eval" : p.GetString("out");
  for (int game = first_game; steps < p.GetInt("min-steps"); ++game) {
    auto episode = explainer.Explain(split, game);
    if (!episode.ok()) return episode.status();
    episode->policy = p.GetString("checkpoint");
    steps += static_cast<int>(episode->steps.size());
    if (game - first_game < reports) {
      if (absl::Status s =
              explain::WriteReport(*episode, absl::StrCat(out, "/", split_name, "-", game));
          !s.ok()) {
        return s;
      }
    }
    const explain::ExplainScores so_far = explain::ScoreExplanations({*episode});
    std::cerr << absl::StrFormat(
        "explain --eval: game %d: %d steps (%d in all), %d visible concepts, %.0f s\n", game,
        episode->steps.size(), steps, so_far.visible_concepts,
        absl::ToDoubleSeconds(absl::Now() - start));
    episodes.push_back(std::move(*episode));
  }
  return episodes;
}

void PrintEvalScores(const std::string& split_name, const explain::ExplainScores& scores) {
  std::cout << absl::StrFormat(
      "explain --eval on %s: %d steps of %d games, %d visible concepts\n"
      "  text path (action -> words -> pixels): pointing %.3f, mean IoU %.3f\n"
      "  baseline (image gradient of the action): pointing %.3f, mean IoU %.3f\n"
      "  completeness gap / |F(x) - F(x')|: words median %.2g (%.0f %% within 1 %%), pixels "
      "median %.2g (%.0f %% within 1 %%)\n",
      split_name, scores.steps, scores.episodes, scores.visible_concepts, scores.pointing,
      scores.iou, scores.baseline_pointing, scores.baseline_iou, scores.median_words_relative_gap,
      100 * scores.words_within_1pct, scores.median_pixels_relative_gap,
      100 * scores.pixels_within_1pct);
}

// --eval: localisation scores over many steps, the text path next to the baseline.
int EvaluateLocalisation(const ArgParser& p, explain::Explainer& explainer,
                         const models::IgOptions& ig, env::Split split) {
  const absl::Time start = absl::Now();
  auto episodes = ExplainGamesForEval(p, explainer, split, start);
  if (!episodes.ok()) return Fail(episodes.status());
  const std::string split_name(env::SplitName(split));
  const explain::ExplainScores scores = explain::ScoreExplanations(*episodes);
  nlohmann::json j = scores.ToJson();
  j["split"] = split_name;
  j["first_game"] = static_cast<int>(p.GetInt("game"));
  j["ig"] = {{"method", models::IgMethodName(ig.method)}, {"steps", ig.n_steps}};
  j["seconds"] = absl::ToDoubleSeconds(absl::Now() - start);
  if (p.GetBool("json")) {
    std::cout << j.dump(1) << std::endl;
  } else {
    PrintEvalScores(split_name, scores);
  }
  return 0;
}

}  // namespace

int Explain(const Args& args) {
  ArgParser p("explain", kExplainSummary);
  AddExplainFlags(p);
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  ApplyThreadsFlag(p);
  auto flags = CheckFlags(p);
  if (!flags.ok()) return Fail(flags.status());
  auto loaded = LoadModels(p);
  if (!loaded.ok()) return Fail(loaded.status());
  const explain::ExplainOptions o = ExplainOptionsFromFlags(p, *flags);
  explain::Explainer explainer(loaded->policy.get(), loaded->captioner.get(), o);
  if (!p.GetBool("eval")) return ExplainOneGame(p, explainer, flags->split);
  return EvaluateLocalisation(p, explainer, o.ig, flags->split);
}

}  // namespace viper::cli
