#include "agent/tiny_policy.h"

#include <cctype>
#include <filesystem>
#include <set>

#include "absl/strings/str_cat.h"
#include "common/file_io.h"
#include "common/random.h"
#include "common/status_macros.h"
#include "env/game.h"
#include "env/household_env.h"
#include "env/renderer.h"
#include "env/rollout.h"
#include "env/service/game_source.h"
#include "env/service/real_game_batch.h"
#include "models/formats/hf_config.h"
#include "models/lm/llama.h"
#include "models/tokenizers/wordlevel_builder.h"
#include "nlohmann/json.hpp"

namespace viper::agent {

namespace {
bool IsWordChar(char c) { return std::isalnum(static_cast<unsigned char>(c)) || c == '_'; }
}  // namespace

std::vector<std::string> WordPieces(absl::string_view text) {
  std::vector<std::string> out;
  size_t i = 0;
  while (i < text.size()) {
    if (std::isspace(static_cast<unsigned char>(text[i]))) {
      ++i;
      continue;
    }
    const bool word = IsWordChar(text[i]);
    size_t j = i;
    while (j < text.size() && !std::isspace(static_cast<unsigned char>(text[j])) && IsWordChar(text[j]) == word) ++j;
    out.emplace_back(text.substr(i, j - i));
    i = j;
  }
  return out;
}

namespace {
// The texts the built-in games speak as env/alfred plays them (ALFWorld's 2.1.1 and 2.1.2+
// grammars): the expert's episode and a few random commands of each game.
template <typename Add>
void AddAlfredTexts(int games, const env::EnvOptions& base, Rng& rng, const Add& add) {
  env::RealGameBatch batch(std::make_shared<env::GeneratedGames>(), 1);
  absl::StatusOr<std::vector<env::GameInfo>> listing = batch.ListGames(env::Split::kTrain, base.seed);
  if (!listing.ok()) return;
  for (int g = 0; g < std::min<int>(games, listing->size()); ++g) {
    env::EnvResetItem item;
    item.split = env::Split::kTrain;
    item.game_index = g;
    item.options = base;
    item.options.render = false;
    item.options.data_version = g % 2 == 0 ? env::DataVersion::k2_1_1 : env::DataVersion::k2_1_3;
    auto obs = batch.Reset({item});
    for (int k = 0; obs.ok() && k < 40; ++k) {
      const env::EnvObservation& o = obs->front();
      add(o.text);
      add(o.goal);
      for (const auto& c : o.admissible_commands) add(c);
      if (o.done || o.admissible_commands.empty()) break;
      const std::string command = k >= 4 && !o.expert_action.empty()
                                      ? o.expert_action
                                      : o.admissible_commands[rng.Uniform(o.admissible_commands.size())];
      obs = batch.Step({{0, command}});
    }
  }
}
}  // namespace

std::vector<std::string> HouseholdVocabulary(int games) {
  std::set<std::string> words;
  auto add = [&](absl::string_view text) {
    for (std::string& w : WordPieces(text)) words.insert(std::move(w));
  };
  for (absl::string_view t : {"Goal: Current Observation: Past Actions: none, Next Action:"}) add(t);
  for (int i = 0; i < 100; ++i) words.insert(absl::StrCat(i));
  env::EnvOptions options;
  env::HouseholdEnv household(options);
  env::Renderer renderer(64);  // only the descriptions are used
  Rng rng(7);
  for (env::Split split : {env::Split::kTrain}) {
    auto set = env::GameSet::Create(split, options.seed);
    if (!set.ok()) continue;
    for (int g = 0; g < std::min(games, set->size()); ++g) {
      auto game = set->Generate(g);
      if (!game.ok()) continue;
      (void)env::RunExpertEpisode(household, *game, &renderer, [&](const env::RolloutStep& s) {
        add(s.observation);
        for (const auto& c : s.admissible) add(c);
        if (s.frame != nullptr) add(s.frame->description);
      });
      add(household.Reset(*game));
      add(household.goal());
      for (int k = 0; k < 8 && !household.done(); ++k) {
        const auto& cmds = household.AdmissibleCommands();
        for (const auto& c : cmds) add(c);
        const std::string command = cmds[rng.Uniform(cmds.size())];
        household.Step(command);
        add(household.observation());
        add(env::DescribeView(household));
      }
    }
  }
  AddAlfredTexts(games, options, rng, add);
  return std::vector<std::string>(words.begin(), words.end());
}

absl::Status CreateTinyPolicy(const std::string& dir, const std::vector<std::string>& vocabulary,
                              const TinyPolicyShape& shape, uint64_t seed) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) return absl::InvalidArgumentError(absl::StrCat("cannot create ", dir, ": ", ec.message()));
  VIPER_ASSIGN_OR_RETURN(std::string text, models::BuildWordLevelTokenizerJson(vocabulary));
  // Whitespace (\w+|[^\w\s]+) instead of WhitespaceSplit, so "pot." and "in/on" split into the
  // words the vocabulary holds.
  nlohmann::json tok = nlohmann::json::parse(text);
  tok["pre_tokenizer"] = {{"type", "Whitespace"}};
  VIPER_RETURN_IF_ERROR(WriteFileAtomically(dir + "/tokenizer.json", tok.dump(1)));
  const int64_t vocab = static_cast<int64_t>(vocabulary.size()) + 4;
  models::LlamaConfig config = models::TinyLlamaConfig(vocab, shape.hidden_size, shape.num_layers, shape.num_heads,
                                                       shape.num_kv_heads, shape.intermediate_size);
  config.max_position_embeddings = 512;
  config.tie_word_embeddings = shape.tie_word_embeddings;
  config.pad_token_id = 0;
  auto model = models::LlamaModelImpl::Random(config, seed);
  return model->SaveFolder(dir);
}

}  // namespace viper::agent
