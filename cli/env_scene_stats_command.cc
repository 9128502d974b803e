// `viper env scene-stats`: scene statistics of the built-in generator's games or of real ALFWorld
// game files, in one layout so the two can be set side by side.
#include <algorithm>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <string>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "cli/commands.h"
#include "common/file_io.h"
#include "env/alfred/game_library.h"
#include "env/alfred/problem.h"
#include "env/catalog.h"
#include "env/game.h"
#include "env/household_env.h"
#include "env/rollout.h"
#include "nlohmann/json.hpp"

namespace viper::cli {
namespace {

using nlohmann::json;

// Pooled samples of every statistic.
struct SceneSamples {
  std::vector<double> receptacles, objects, per_receptacle, openable_share, instances_per_type,
      expert_length;
  int scenes = 0;
};

json Summary(std::vector<double> v) {
  if (v.empty()) return {{"n", 0}};
  std::sort(v.begin(), v.end());
  double sum = 0;
  for (double x : v) sum += x;
  const double median =
      v.size() % 2 ? v[v.size() / 2] : (v[v.size() / 2 - 1] + v[v.size() / 2]) / 2;
  return {{"n", v.size()}, {"mean", sum / v.size()}, {"median", median}, {"max", v.back()}};
}

void AddInstances(const std::map<std::string, int>& per_type, SceneSamples* s) {
  for (const auto& [type, n] : per_type) s->instances_per_type.push_back(n);
}

absl::Status BuiltinSamples(env::Split split, const env::EnvOptions& options, int limit,
                            SceneSamples* s) {
  absl::StatusOr<env::GameSet> set = env::GameSet::Create(split, options.seed);
  if (!set.ok()) return set.status();
  env::EnvOptions eo = options;
  eo.render = false;
  env::HouseholdEnv household(eo);
  const env::Catalog& cat = env::Catalog::Get();
  const int games = limit > 0 ? std::min(limit, set->size()) : set->size();
  for (int i = 0; i < games; ++i) {
    absl::StatusOr<env::Game> game = set->Generate(i);
    if (!game.ok()) return game.status();
    const env::FloorPlan& plan = *game->plan;
    ++s->scenes;
    s->receptacles.push_back(plan.receptacles.size());
    // Lamps standing on receptacles are objects in ALFWorld's files; count them as such.
    std::vector<int> contents(plan.receptacles.size(), 0);
    std::map<std::string, int> per_type;
    for (const env::ObjectInstance& o : game->objects) {
      ++contents[o.receptacle];
      ++per_type[cat.object(o.type).name];
    }
    int lamps_on_receptacles = 0;
    for (const env::LampInstance& l : plan.lamps) {
      if (l.receptacle >= 0) {
        ++contents[l.receptacle];
        ++lamps_on_receptacles;
      }
      ++per_type[std::string(env::LampTypeName(l.type))];
    }
    s->objects.push_back(game->objects.size() + lamps_on_receptacles);
    int openable = 0;
    for (size_t r = 0; r < plan.receptacles.size(); ++r) {
      s->per_receptacle.push_back(contents[r]);
      openable += cat.receptacle(plan.receptacles[r].type).openable;
    }
    s->openable_share.push_back(static_cast<double>(openable) / plan.receptacles.size());
    AddInstances(per_type, s);
    absl::StatusOr<env::EpisodeSummary> expert =
        env::RunExpertEpisode(household, *game, nullptr, {});
    if (!expert.ok()) return expert.status();
    if (expert->won) s->expert_length.push_back(expert->steps);
  }
  return absl::OkStatus();
}

// The real expert's lengths of won episodes, from transcripts (policy "expert").
// The won expert episodes of `split` in the transcripts (other splits' lines are left out).
absl::Status RealExpertLengths(const std::string& transcripts, const std::string& data,
                               const std::string& split, SceneSamples* s) {
  if (transcripts.empty()) return absl::OkStatus();
  absl::StatusOr<std::shared_ptr<env::alfred::GameLibrary>> library =
      env::alfred::GameLibrary::Open(data);
  if (!library.ok()) return library.status();
  const std::string& root = (*library)->root();
  const std::string folder = env::alfred::SplitFolder(root, split);
  std::ifstream in(transcripts);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open --transcripts ", transcripts));
  std::string line;
  while (std::getline(in, line)) {
    json e = json::parse(line, nullptr, false);
    if (e.is_discarded() || e.value("policy", "") != "expert") continue;
    if (env::alfred::SplitFolder(root, e.value("split", "")) != folder) continue;
    if (e["steps"].back().value("won", false)) s->expert_length.push_back(e["steps"].size() - 1);
  }
  return absl::OkStatus();
}

absl::Status RealSamples(const std::string& data, const std::string& split, int limit,
                         SceneSamples* s) {
  // The games as both engines list them (ALFWorld's loader rules, path order).
  absl::StatusOr<std::shared_ptr<env::alfred::GameLibrary>> library =
      env::alfred::GameLibrary::Open(data);
  if (!library.ok()) return library.status();
  absl::StatusOr<std::shared_ptr<const std::vector<env::alfred::GameFile>>> listed =
      (*library)->List(split);
  if (!listed.ok()) return listed.status();
  std::vector<std::string> files;
  for (const env::alfred::GameFile& g : **listed) files.push_back(g.path);
  if (limit > 0 && static_cast<int>(files.size()) > limit) files.resize(limit);
  using env::alfred::Kind;
  using env::alfred::Pred;
  for (const std::string& path : files) {
    absl::StatusOr<env::alfred::Problem> p = env::alfred::LoadTwPddl(path);
    if (!p.ok()) return p.status();
    ++s->scenes;
    const int receptacles = p->count(Kind::kReceptacle), objects = p->count(Kind::kObject);
    std::vector<int> contents(receptacles, 0);
    std::vector<bool> placed(objects, false);
    int openable = 0;
    for (const auto& [pred, a] : p->init) {
      if (pred == Pred::kInReceptacle) {
        ++contents[a[1]];
        placed[a[0]] = true;
      }
      if (pred == Pred::kOpenable) ++openable;
    }
    std::map<std::string, int> per_type;
    int placed_count = 0;
    for (int o = 0; o < objects; ++o) {
      if (!placed[o]) continue;  // type-name constants and objects in no receptacle (windows, ...)
      ++placed_count;
      const std::string& name = p->of(Kind::kObject)[o].name;
      ++per_type[name.substr(0, name.rfind(' '))];
    }
    s->receptacles.push_back(receptacles);
    s->objects.push_back(placed_count);
    for (int c : contents) s->per_receptacle.push_back(c);
    s->openable_share.push_back(receptacles ? static_cast<double>(openable) / receptacles : 0);
    AddInstances(per_type, s);
  }
  return absl::OkStatus();
}

}  // namespace

int EnvSceneStats(const Args& args) {
  ArgParser p(
      "env scene-stats",
      "Scene statistics (receptacles and objects per scene, objects per receptacle, share of "
      "receptacles that open, instances per object type, expert episode length) of the built-in "
      "generator's games, or with --data of real ALFWorld game files.");
  p.AddRequired("split",
                "the split (built-in: train, valid_seen, valid_unseen; real: its folder name)");
  p.AddString("data", "",
              "an ALFWorld data folder: real game files instead of the built-in generator");
  p.AddString("transcripts", "", "real: the real expert's episode lengths from these transcripts");
  p.AddInt("limit", 0, "the first N games only (0 = all)");
  p.AddBool("json", "print JSON");
  AddEnvFlags(p);
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  SceneSamples s;
  if (!p.GetString("data").empty()) {
    if (absl::Status st =
            RealSamples(p.GetString("data"), p.GetString("split"), p.GetInt("limit"), &s);
        !st.ok())
      return Fail(st);
    if (absl::Status st = RealExpertLengths(p.GetString("transcripts"), p.GetString("data"),
                                            p.GetString("split"), &s); !st.ok())
      return Fail(st);
  } else {
    absl::StatusOr<env::EnvOptions> options = EnvOptionsFromFlags(p);
    if (!options.ok()) return Fail(options.status());
    absl::StatusOr<env::Split> split = env::ParseSplit(p.GetString("split"));
    if (!split.ok()) return Fail(split.status());
    if (absl::Status st = BuiltinSamples(*split, *options, p.GetInt("limit"), &s); !st.ok())
      return Fail(st);
  }
  const json out = {{"source", p.GetString("data").empty() ? "builtin" : "real"},
                    {"split", p.GetString("split")},
                    {"scenes", s.scenes},
                    {"receptacles_per_scene", Summary(s.receptacles)},
                    {"objects_per_scene", Summary(s.objects)},
                    {"objects_per_receptacle", Summary(s.per_receptacle)},
                    {"share_of_receptacles_that_open", Summary(s.openable_share)},
                    {"instances_per_object_type", Summary(s.instances_per_type)},
                    {"expert_length_won", Summary(s.expert_length)}};
  if (p.GetBool("json")) {
    std::cout << out.dump(1) << "\n";
    return 0;
  }
  std::cout << absl::StrFormat("%s %s: %d scenes\n", out["source"].get<std::string>(),
                               p.GetString("split"), s.scenes);
  for (const char* key :
       {"receptacles_per_scene", "objects_per_scene", "objects_per_receptacle",
        "share_of_receptacles_that_open", "instances_per_object_type", "expert_length_won"}) {
    const json& j = out[key];
    if (j["n"].get<int>() == 0) {
      std::cout << absl::StrFormat("  %-32s -\n", key);
      continue;
    }
    std::cout << absl::StrFormat("  %-32s mean %6.2f  median %6.2f  max %6.2f\n", key,
                                 j["mean"].get<double>(), j["median"].get<double>(),
                                 j["max"].get<double>());
  }
  return 0;
}

}  // namespace viper::cli
