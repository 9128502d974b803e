// viper policy init, viper learner bc, viper eval: the embedded policy, behavioural cloning and
// the Table-1 evaluation.
#include <cmath>
#include <filesystem>
#include <iostream>

#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "agent/evaluation.h"
#include "agent/policy.h"
#include "agent/tiny_policy.h"
#include "captioner_service/florence/florence_captioner.h"
#include "cli/commands.h"
#include "common/status_macros.h"
#include "learner/bc_trainer.h"
#include "learner/demonstrations.h"
#include "nlohmann/json.hpp"

namespace viper::cli {

namespace {

void AddPerceptionFlags(ArgParser& p) {
  p.AddString("perception", "caption",
              "what the policy reads: caption, text_oracle or ground_truth");
  p.AddString("captioner", "runs/captioner",
              "captioner folder (Hugging Face Florence-2 layout) for --perception caption");
}

// The describer for --perception; `captioner` keeps the loaded model alive.
absl::StatusOr<std::unique_ptr<agent::Describer>> DescriberFromFlags(
    const ArgParser& p, std::unique_ptr<captioner_service::FlorenceCaptioner>* captioner) {
  VIPER_ASSIGN_OR_RETURN(learner::Perception perception,
                         learner::ParsePerception(p.GetString("perception")));
  switch (perception) {
    case learner::Perception::kTextOracle:
      return agent::MakeTextOracleDescriber();
    case learner::Perception::kGroundTruth:
      return agent::MakeGroundTruthDescriber();
    case learner::Perception::kCaption:
      break;
  }
  VIPER_ASSIGN_OR_RETURN(*captioner, captioner_service::FlorenceCaptioner::Load(p.GetString("captioner")));
  return agent::MakeCaptionerDescriber(captioner->get(), captioner_service::CaptionSettings());
}

void Print(const std::string& line) { std::cout << line << std::endl; }

}  // namespace

int PolicyInit(const Args& args) {
  ArgParser p(
      "policy init",
      "Creates the embedded policy: a tiny Llama with a WordLevel tokenizer.json built from "
      "the household environment's texts, randomly initialised, as a Hugging Face folder.");
  p.AddRequired("out", "folder to write");
  p.AddInt("vocab-games", 400, "train games whose texts form the vocabulary");
  p.AddInt("hidden", 128, "hidden size");
  p.AddInt("layers", 2, "decoder layers");
  p.AddInt("heads", 4, "attention heads");
  p.AddInt("kv-heads", 2, "key/value heads");
  p.AddInt("ffn", 384, "MLP width");
  p.AddString(
      "tie-embeddings", "yes",
      "yes: the output layer shares the input embeddings (as Llama-3.2-1B does), so copying a word "
      "from the prompt into an action needs no per-word output weights; no: separate lm_head");
  p.AddInt("seed", 1, "initialisation seed");
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  const std::string tie = p.GetString("tie-embeddings");
  if (tie != "yes" && tie != "no")
    return Fail(absl::InvalidArgumentError("--tie-embeddings must be yes or no"));
  const auto words = agent::HouseholdVocabulary(static_cast<int>(p.GetInt("vocab-games")));
  agent::TinyPolicyShape shape{p.GetInt("hidden"),   p.GetInt("layers"), p.GetInt("heads"),
                               p.GetInt("kv-heads"), p.GetInt("ffn"),    tie == "yes"};
  if (auto s = agent::CreateTinyPolicy(p.GetString("out"), words, shape, p.GetInt("seed")); !s.ok())
    return Fail(s);
  Print(absl::StrFormat("policy: %d words + 4 specials, hidden %d x %d layers, written to %s",
                        words.size(), shape.hidden_size, shape.num_layers, p.GetString("out")));
  return 0;
}

int LearnerBc(const Args& args) {
  ArgParser p("learner bc",
              "Behavioural cloning of the policy on expert demonstrations (viper expert --out); "
              "evaluates valid_seen after every epoch and keeps the best epoch in OUT/best.");
  p.AddRequired("policy", "base policy folder (viper policy init, or a Hugging Face checkpoint)");
  p.AddRequired("demos", "demonstrations folder");
  p.AddRequired("out", "output folder");
  AddPerceptionFlags(p);
  p.AddInt("epochs", 8, "epochs");
  p.AddDouble("minutes", 0, "stop starting epochs after this many minutes (0 = no limit)");
  p.AddInt("batch", 16, "decisions per step");
  p.AddInt("length-group", 0,
           "sort each window of this many batches by padded shape before cutting it into batches "
           "(0 = off)");
  p.AddDouble("lr", 1e-3, "Adam learning rate");
  p.AddString("lr-schedule", "cosine",
              "cosine (50 warm-up steps, then a cosine decay to 0 over --epochs) or constant");
  p.AddString("train-base", "auto",
              "also train the base weights: yes, no, or auto (yes for a base made by policy init)");
  p.AddInt("eval-games", 60, "valid_seen games per epoch (0 = all)");
  p.AddDouble("lm-weight", -1,
              "weight of the next-token loss on prompts + expert actions (-1: 1 when the base is "
              "trained, else 0)");
  AddThreadsFlag(p);
  AddEnvFlags(p);
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  ApplyThreadsFlag(p);
  auto env_options = EnvOptionsFromFlags(p);
  if (!env_options.ok()) return Fail(env_options.status());
  // Every flag is checked before the policy loads and the demonstrations are captioned (a minute
  // for the quickstart's), so a typo fails at once.
  learner::BcOptions o;
  o.out_dir = p.GetString("out");
  o.epochs = static_cast<int>(p.GetInt("epochs"));
  o.minutes = p.GetDouble("minutes");
  o.batch_size = static_cast<int>(p.GetInt("batch"));
  o.learning_rate = p.GetDouble("lr");
  o.lr_schedule = p.GetString("lr-schedule");
  o.length_group_batches = static_cast<int>(p.GetInt("length-group"));
  o.eval_games = static_cast<int>(p.GetInt("eval-games"));
  o.env = *env_options;
  o.progress = Print;
  const std::string tb = p.GetString("train-base");
  if (tb != "auto" && tb != "yes" && tb != "no")
    return Fail(absl::InvalidArgumentError("--train-base must be yes, no or auto"));
  const double lm_weight = p.GetDouble("lm-weight");
  if (lm_weight != -1 && !(std::isfinite(lm_weight) && lm_weight >= 0))
    return Fail(
        absl::InvalidArgumentError("--lm-weight must be a finite number >= 0 (or -1 for auto)"));
  if (auto s = learner::ValidateBcOptions(o); !s.ok()) return Fail(s);

  std::unique_ptr<captioner_service::FlorenceCaptioner> cap;
  auto describer = DescriberFromFlags(p, &cap);
  if (!describer.ok()) return Fail(describer.status());
  auto policy = agent::Policy::Load(p.GetString("policy"), "");
  if (!policy.ok()) return Fail(policy.status());
  // A base made by `policy init` carries no pretraining: nothing to preserve.
  o.train_base = tb == "auto" ? std::filesystem::exists(std::filesystem::path(p.GetString("policy")) /
                                                        "tokenizer.json") &&
                                    (*policy)->model().config().hidden_size <= 512
                              : tb == "yes";
  o.lm_weight = lm_weight == -1 ? (o.train_base ? 1.0 : 0.0) : lm_weight;
  o.eval_describer = describer->get();

  learner::DemonstrationOptions dopt;
  dopt.demos_dir = p.GetString("demos");
  dopt.perception = *learner::ParsePerception(p.GetString("perception"));
  dopt.captioner = cap.get();
  dopt.progress = Print;
  auto demos = learner::LoadDemonstrations(dopt);
  if (!demos.ok()) return Fail(demos.status());
  Print(absl::StrFormat(
      "bc: %d decisions from %d successful demonstrations (%d frames captioned now)",
      demos->steps.size(), demos->episodes, demos->captioned_frames));
  auto result = learner::TrainBehaviourCloning(policy->get(), *demos, o);
  if (!result.ok()) return Fail(result.status());
  Print(absl::StrFormat("bc: best epoch %d, valid_seen success %.3f, saved to %s",
                        result->best_epoch, result->best_success, result->best_dir));
  return 0;
}

int Eval(const Args& args) {
  ArgParser p(
      "eval",
      "Success rate and mean length of successful episodes per task type and on average, laid out "
      "like the paper's Table 1, for a policy checkpoint and baselines.");
  p.AddString("checkpoint", "",
              "policy checkpoint folder (adapter + value head, and the base or its path)");
  p.AddString("base", "", "base policy folder, overriding the one the checkpoint names");
  p.AddString("split", "valid_unseen", "train, valid_seen or valid_unseen");
  p.AddString("agents", "policy",
              "comma-separated rows: policy, expert, random, oracle (the checkpoint reading the "
              "env's text instead of captions)");
  p.AddString("name", "policy", "row name of the checkpoint");
  AddPerceptionFlags(p);
  p.AddInt("max-games", 0, "first N games of the split (0 = all)");
  p.AddInt("envs", 8, "environments played at once");
  p.AddBool("sample", "sample actions instead of greedy");
  p.AddInt("sample-seed", -1,
           "seed of --sample's draws (-1: the game seed), to average over several");
  p.AddDouble("temperature", 1.0, "--sample draws from softmax(scores / T) (policy.temperature of a run)");
  AddThreadsFlag(p);
  p.AddBool("json", "print JSON");
  AddEnvFlags(p);
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  ApplyThreadsFlag(p);
  auto env_options = EnvOptionsFromFlags(p);
  if (!env_options.ok()) return Fail(env_options.status());
  auto split = env::ParseSplit(p.GetString("split"));
  if (!split.ok()) return Fail(split.status());
  if (p.GetInt("sample-seed") < -1)
    return Fail(absl::InvalidArgumentError("--sample-seed must be -1 or >= 0"));
  const uint64_t sample_seed = p.GetInt("sample-seed") < 0
                                   ? env_options->seed
                                   : static_cast<uint64_t>(p.GetInt("sample-seed"));
  const double temperature = p.GetDouble("temperature");
  if (!(temperature > 0) || !std::isfinite(temperature))
    return Fail(absl::InvalidArgumentError("--temperature must be a finite number > 0"));
  agent::EvaluationOptions eo;
  eo.split = *split;
  eo.max_games = static_cast<int>(p.GetInt("max-games"));
  eo.num_envs = static_cast<int>(p.GetInt("envs"));
  eo.env = *env_options;
  if (!p.GetBool("json")) eo.progress = [](const std::string& s) { std::cerr << s << std::endl; };

  std::vector<std::pair<std::string, agent::SuccessTable>> rows;
  std::unique_ptr<agent::Policy> policy;
  auto need_policy = [&]() -> absl::Status {
    if (policy) return absl::OkStatus();
    if (p.GetString("checkpoint").empty())
      return absl::InvalidArgumentError("--checkpoint is required for this agent");
    agent::PolicyOptions po;
    po.temperature = temperature;
    VIPER_ASSIGN_OR_RETURN(
        policy, agent::LoadPolicyCheckpoint(p.GetString("checkpoint"), p.GetString("base"), po));
    return absl::OkStatus();
  };
  for (absl::string_view agent_name :
       absl::StrSplit(p.GetString("agents"), ',', absl::SkipEmpty())) {
    absl::StatusOr<agent::SuccessTable> table;
    std::string row(agent_name);
    if (agent_name == "expert") {
      table = agent::EvaluateExpert(eo);
    } else if (agent_name == "random") {
      auto describer = agent::MakeTextOracleDescriber();  // unread: random ignores it
      agent::RandomChooser chooser(env_options->seed);
      table = agent::Evaluate(eo, describer.get(), &chooser);
    } else if (agent_name == "policy" || agent_name == "oracle") {
      if (auto s = need_policy(); !s.ok()) return Fail(s);
      std::unique_ptr<captioner_service::FlorenceCaptioner> cap;
      absl::StatusOr<std::unique_ptr<agent::Describer>> describer =
          agent_name == "oracle"
              ? absl::StatusOr<std::unique_ptr<agent::Describer>>(agent::MakeTextOracleDescriber())
              : DescriberFromFlags(p, &cap);
      if (!describer.ok()) return Fail(describer.status());
      agent::PolicyChooser chooser(policy.get(), !p.GetBool("sample"), sample_seed);
      table = agent::Evaluate(eo, describer->get(), &chooser);
      row = agent_name == "oracle" ? p.GetString("name") + " (text oracle)" : p.GetString("name");
    } else {
      return Fail(absl::InvalidArgumentError(absl::StrCat(
          "unknown agent \"", agent_name, "\" (expected policy, expert, random or oracle)")));
    }
    if (!table.ok()) return Fail(table.status());
    rows.push_back({row, *table});
  }
  if (p.GetBool("json")) {
    nlohmann::json j = {{"split", env::SplitName(*split)}, {"rows", nlohmann::json::object()}};
    for (const auto& [name, t] : rows) j["rows"][name] = t.ToJson();
    std::cout << j.dump(1) << std::endl;
  } else {
    std::cout << "split " << env::SplitName(*split) << "\n" << agent::FormatTable(rows);
  }
  return 0;
}

}  // namespace viper::cli
