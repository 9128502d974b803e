#include "config/run_config.h"

#include <cstdlib>
#include <functional>
#include <algorithm>
#include <map>

#include <yaml-cpp/yaml.h>

#include "absl/strings/str_cat.h"
#include "common/file_io.h"
#include "common/status_macros.h"
#include "common/validation.h"
#include "config/collective_backend.h"
#include "models/core/device.h"

namespace viper::config {

namespace {

using Setter = std::function<absl::Status(const YAML::Node&)>;

template <typename T>
Setter Bind(T* field) {
  return [field](const YAML::Node& n) -> absl::Status {
    try {
      *field = n.as<T>();
    } catch (const YAML::Exception&) {
      return absl::InvalidArgumentError("has the wrong type");
    }
    return absl::OkStatus();
  };
}

}  // namespace

nlohmann::json RunConfig::TrainingFingerprint() const {
  nlohmann::json f = {{"seed", seed},
          {"policy", {{"base", policy_base}, {"init", policy_init}, {"normalisation", normalisation},
                      {"temperature", temperature}, {"perception", perception}}},
          {"learner", {{"ranks", ranks}, {"steps_per_update", steps_per_update}, {"max_policy_lag", max_policy_lag}}},
          {"ppo", {{"epochs", ppo.epochs}, {"minibatch_size", ppo.minibatch_size}, {"clip", ppo.clip},
                   {"entropy_coef", ppo.entropy_coef}, {"value_coef", ppo.value_coef},
                   {"max_grad_norm", ppo.max_grad_norm}, {"gamma", ppo.gamma}, {"lambda", ppo.lambda},
                   {"learning_rate", ppo.learning_rate}, {"normalise_advantages", ppo.normalise_advantages},
                   {"target_kl", ppo.target_kl}, {"value_fit_epochs", ppo.value_fit_epochs},
                   {"value_fit_learning_rate", ppo.value_fit_learning_rate},
                   {"reference_kl_coef", ppo.reference_kl_coef}, {"baseline", ppo.baseline}}}};
  // Only when on, so that the runs from before lockstep existed still resume.
  if (lockstep) {
    f["learner"]["lockstep"] = true;
    f["learner"]["episodes_per_update"] = episodes_per_update;
    f["learner"]["actors"] = actors;
  }
  return f;
}

int RunConfig::LockstepShare() const { return episodes_per_update / std::max(1, actors); }

int RunConfig::ActorStepsPerVersion() const {
  if (steps_per_version != 0) return steps_per_version;
  const int n = std::max(1, actors);
  return std::max(1, (steps_per_update + n - 1) / n);
}

absl::Status RunConfig::Validate() const {
  auto bad = [](const std::string& what) { return absl::InvalidArgumentError(what); };
  if (name.empty() || name.find('/') != std::string::npos) return bad("run.name must be a non-empty folder name");
  if (policy_base.empty()) return bad("policy.base is required (a Hugging Face model folder)");
  if (normalisation != "token_mean" && normalisation != "sum") return bad("policy.normalisation must be token_mean or sum");
  if (!IsFinitePositive(temperature)) return bad("policy.temperature must be a finite number > 0");
  if (perception != "caption" && perception != "text_oracle" && perception != "ground_truth") {
    return bad("policy.perception must be caption, text_oracle or ground_truth");
  }
  auto parsed_device = models::ParseDevice(device);
  if (!parsed_device.ok()) return bad(absl::StrCat("policy.", parsed_device.status().message()));
  if (auto d = models::ParseDtype(dtype); !d.ok()) return bad(absl::StrCat("policy.", d.status().message()));
  if (auto d = models::ParseDevice(captioner_device); !d.ok()) {
    return bad(absl::StrCat("captioner.", d.status().message()));
  }
  auto backend = ParseCollectiveBackend(learner_backend);
  if (!backend.ok()) return bad(absl::StrCat("learner.backend: ", backend.status().message()));
  if (*backend == CollectiveBackend::kNccl && !parsed_device->is_cuda()) {
    return bad(absl::StrCat("learner.backend nccl needs policy.device cuda (it is "", device, "")"));
  }
  if (ranks < 1 || ranks > 64) return bad("learner.ranks must be 1..64");
  if (updates < 0) return bad("learner.updates must be >= 0");
  if (steps_per_update < 1) return bad("learner.steps_per_update must be >= 1");
  if (max_policy_lag < 0) return bad("learner.max_policy_lag must be >= 0");
  if (lockstep) {
    if (max_policy_lag != 0) {
      return bad(absl::StrCat("learner.lockstep needs learner.max_policy_lag 0 (it is ", max_policy_lag,
                              "): every episode of an update is acted by the version before it"));
    }
    if (actors < 1 || episodes_per_update < actors || episodes_per_update % actors != 0) {
      return bad(absl::StrCat("learner.lockstep needs learner.episodes_per_update to be a positive multiple of ",
                              "actors.count (", episodes_per_update, " episodes, ", actors, " actors)"));
    }
  } else if (episodes_per_update != 0) {
    return bad("learner.episodes_per_update is for learner.lockstep: true (steps_per_update sizes asynchronous updates)");
  }
  if (checkpoint_every < 1) return bad("learner.checkpoint_every must be >= 1");
  if (min_free_mb < 0) return bad("learner.min_free_mb must be >= 0 (0: no reserve)");
  if (keep_checkpoints < 1) return bad("learner.keep_checkpoints must be >= 1");
  if (ppo.epochs < 1 || ppo.minibatch_size < 1) return bad("ppo.epochs and ppo.minibatch_size must be >= 1");
  if (!(ppo.clip > 0) || !(ppo.learning_rate > 0) || !(ppo.max_grad_norm > 0)) {
    return bad("ppo.clip, ppo.learning_rate and ppo.max_grad_norm must be > 0");
  }
  if (!IsFiniteNonNegative(ppo.reference_kl_coef)) {
    return bad("ppo.reference_kl_coef must be a finite number >= 0 (0 = off)");
  }
  if (ppo.baseline != "critic" && ppo.baseline != "task_mean") {
    return bad(absl::StrCat("ppo.baseline is \"", ppo.baseline, "\"; expected critic or task_mean"));
  }
  if (ppo.value_fit_epochs < 0) return bad("ppo.value_fit_epochs must be >= 0 (0 = off)");
  if (!IsFinitePositive(ppo.value_fit_learning_rate)) {
    return bad("ppo.value_fit_learning_rate must be a finite number > 0");
  }
  if (!IsFiniteNonNegative(ppo.target_kl)) return bad("ppo.target_kl must be a finite number >= 0 (0 = off)");
  if (!(ppo.gamma >= 0 && ppo.gamma <= 1) || !(ppo.lambda >= 0 && ppo.lambda <= 1)) return bad("ppo.gamma and ppo.lambda must be in [0, 1]");
  if (actors < 0 || actors > 256) return bad("actors.count must be 0..256");
  if (envs_per_actor < 1 || envs_per_actor > 256) return bad("actors.envs_per_actor must be 1..256");
  for (int port : {captioner_port, learner_port}) if (port < 1 || port > 65535) return bad("ports must be 1..65535");
  if (threads < 1) return bad("run.threads must be >= 1");
  for (const auto& [key, host] : {std::pair<const char*, const std::string*>{"run.bind", &bind_host},
                                  {"learner.host", &learner_host}, {"captioner.host", &captioner_host}}) {
    if (host->empty() || host->find_first_of(" /:\t") != std::string::npos) {
      return bad(absl::StrCat(key, " must be a host name or IPv4 address without a port, got \"", *host, "\""));
    }
  }
  return env.Validate();
}

absl::StatusOr<RunConfig> ParseRunConfig(const std::string& text, const std::string& source) {
  RunConfig c;
  YAML::Node root;
  try {
    root = YAML::Load(text);
  } catch (const YAML::Exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(source, ": invalid YAML: ", e.what()));
  }
  const std::map<std::string, std::map<std::string, Setter>> sections = {
      {"run", {{"name", Bind(&c.name)}, {"dir", Bind(&c.runs_dir)}, {"seed", Bind(&c.seed)},
               {"auth_token", Bind(&c.auth_token)}, {"threads", Bind(&c.threads)},
               {"bind", Bind(&c.bind_host)}}},
      {"policy", {{"base", Bind(&c.policy_base)}, {"init", Bind(&c.policy_init)},
                  {"normalisation", Bind(&c.normalisation)}, {"temperature", Bind(&c.temperature)},
                  {"perception", Bind(&c.perception)}, {"device", Bind(&c.device)},
                  {"dtype", Bind(&c.dtype)}}},
      {"captioner", {{"model", Bind(&c.captioner_model)}, {"port", Bind(&c.captioner_port)},
                     {"host", Bind(&c.captioner_host)}, {"device", Bind(&c.captioner_device)},
                     {"max_batch", Bind(&c.captioner_max_batch)}, {"max_wait_ms", Bind(&c.captioner_max_wait_ms)}}},
      {"learner", {{"port", Bind(&c.learner_port)}, {"host", Bind(&c.learner_host)}, {"ranks", Bind(&c.ranks)}, {"updates", Bind(&c.updates)},
                   {"backend", Bind(&c.learner_backend)},
                   {"steps_per_update", Bind(&c.steps_per_update)}, {"max_policy_lag", Bind(&c.max_policy_lag)},
                   {"lockstep", Bind(&c.lockstep)}, {"episodes_per_update", Bind(&c.episodes_per_update)},
                   {"checkpoint_every", Bind(&c.checkpoint_every)}, {"min_free_mb", Bind(&c.min_free_mb)}, {"keep_checkpoints", Bind(&c.keep_checkpoints)},
                   {"metrics_port", Bind(&c.learner_metrics_port)}}},
      {"ppo", {{"epochs", Bind(&c.ppo.epochs)}, {"minibatch_size", Bind(&c.ppo.minibatch_size)},
               {"clip", Bind(&c.ppo.clip)}, {"entropy_coef", Bind(&c.ppo.entropy_coef)},
               {"value_coef", Bind(&c.ppo.value_coef)}, {"max_grad_norm", Bind(&c.ppo.max_grad_norm)},
               {"gamma", Bind(&c.ppo.gamma)}, {"lambda", Bind(&c.ppo.lambda)},
               {"learning_rate", Bind(&c.ppo.learning_rate)}, {"normalise_advantages", Bind(&c.ppo.normalise_advantages)},
               {"target_kl", Bind(&c.ppo.target_kl)}, {"value_fit_epochs", Bind(&c.ppo.value_fit_epochs)},
               {"value_fit_learning_rate", Bind(&c.ppo.value_fit_learning_rate)},
               {"reference_kl_coef", Bind(&c.ppo.reference_kl_coef)}, {"baseline", Bind(&c.ppo.baseline)}}},
      {"actors", {{"count", Bind(&c.actors)}, {"envs_per_actor", Bind(&c.envs_per_actor)},
                  {"split", Bind(&c.actor_split)}, {"metrics_port_base", Bind(&c.actor_metrics_port_base)},
                  {"steps_per_version", Bind(&c.steps_per_version)}}},
  };
  if (root.IsDefined() && !root.IsNull()) {
    if (!root.IsMap()) return absl::InvalidArgumentError(absl::StrCat(source, ": the top level must be a mapping"));
    for (const auto& section : root) {
      const std::string name = section.first.as<std::string>();
      if (name == "env" || name == "tls") continue;  // ParseEnvOptions reads them
      auto it = sections.find(name);
      if (it == sections.end()) return absl::InvalidArgumentError(absl::StrCat(source, ": unknown section \"", name, "\""));
      if (!section.second.IsMap()) return absl::InvalidArgumentError(absl::StrCat(source, ": ", name, " must be a mapping"));
      for (const auto& kv : section.second) {
        const std::string key = kv.first.as<std::string>();
        auto setter = it->second.find(key);
        if (setter == it->second.end()) {
          return absl::InvalidArgumentError(absl::StrCat(source, ": unknown key ", name, ".", key));
        }
        if (absl::Status s = setter->second(kv.second); !s.ok()) {
          return absl::InvalidArgumentError(absl::StrCat(source, ": ", name, ".", key, " ", s.message()));
        }
      }
    }
  }
  VIPER_ASSIGN_OR_RETURN(c.env, env::ParseEnvOptions(text, source));
  c.tls = c.env.source.tls;
  if (c.auth_token.empty()) {
    if (const char* t = std::getenv("VIPER_AUTH_TOKEN"); t != nullptr) c.auth_token = t;
  }
  if (absl::Status s = c.Validate(); !s.ok()) return absl::InvalidArgumentError(absl::StrCat(source, ": ", s.message()));
  return c;
}

absl::StatusOr<RunConfig> LoadRunConfig(const std::string& path) {
  VIPER_ASSIGN_OR_RETURN(std::string text, ReadTextFile(path));
  return ParseRunConfig(text, path);
}

}  // namespace viper::config
