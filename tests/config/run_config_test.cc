#include "config/run_config.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdlib>
#include <fstream>

#include "absl/strings/str_cat.h"

namespace viper::config {
namespace {

using ::testing::AllOf;
using ::testing::HasSubstr;

constexpr char kSource[] = "configs/test_run.yaml";
constexpr char kBase[] = "policy:\n  base: /models/tiny\n";

class RunConfigTest : public ::testing::Test {
 protected:
  // The token fallback reads the environment: keep the tests independent of the caller's.
  void SetUp() override { ::unsetenv("VIPER_AUTH_TOKEN"); }
};

absl::StatusOr<RunConfig> Parse(const std::string& extra) {
  return ParseRunConfig(kBase + extra, kSource);
}

std::string ErrorOf(const std::string& text) {
  auto c = ParseRunConfig(text, kSource);
  EXPECT_FALSE(c.ok()) << "accepted:\n" << text;
  EXPECT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument) << c.status();
  return std::string(c.status().message());
}

TEST_F(RunConfigTest, Defaults) {
  auto c = Parse("");
  ASSERT_TRUE(c.ok()) << c.status();
  const RunConfig d;
  EXPECT_EQ(c->policy_base, "/models/tiny");
  EXPECT_EQ(c->name, "run");
  EXPECT_EQ(c->runs_dir, "runs");
  EXPECT_EQ(c->run_dir(), "runs/run");
  EXPECT_EQ(c->seed, 1u);
  EXPECT_TRUE(c->auth_token.empty());
  EXPECT_EQ(c->normalisation, "token_mean");
  EXPECT_EQ(c->perception, "caption");
  EXPECT_EQ(c->ranks, 1);
  EXPECT_EQ(c->updates, 20);
  EXPECT_EQ(c->steps_per_update, 400);
  EXPECT_EQ(c->max_policy_lag, 1);
  EXPECT_EQ(c->checkpoint_every, 5);
  EXPECT_EQ(c->keep_checkpoints, 3);
  EXPECT_EQ(c->actors, 2);
  EXPECT_EQ(c->envs_per_actor, 4);
  EXPECT_EQ(c->actor_split, "train");
  EXPECT_EQ(c->steps_per_version, 0);
  EXPECT_EQ(c->threads, 1);
  EXPECT_EQ(c->ppo.epochs, d.ppo.epochs);
  EXPECT_EQ(c->ppo.minibatch_size, 250);
  EXPECT_DOUBLE_EQ(c->ppo.clip, 0.2);
  EXPECT_DOUBLE_EQ(c->ppo.gamma, 0.99);
  EXPECT_DOUBLE_EQ(c->ppo.learning_rate, 1e-4);
  EXPECT_TRUE(c->ppo.normalise_advantages);
  EXPECT_EQ(c->env.episode_cap, 30);
  EXPECT_EQ(c->env.image_size, 300);
  EXPECT_TRUE(c->env.render);
  EXPECT_EQ(c->learner_port, 50070);
  EXPECT_EQ(c->captioner_port, 50071);
  EXPECT_EQ(c->bind_host, "127.0.0.1");  // a local run stays private by default
  EXPECT_EQ(c->learner_host, "127.0.0.1");
}

TEST_F(RunConfigTest, ShippedConfigsParse) {
  const char* root = std::getenv("VIPER_SOURCE_DIR");
  ASSERT_NE(root, nullptr) << "ctest sets VIPER_SOURCE_DIR";
  int seen = 0;
  for (const char* name : {"quickstart.yaml", "quickstart-smoke.yaml", "bench-system.yaml",
                           "paper-florence2-mistral7b.yaml", "cluster-k8s.yaml"}) {
    auto c = LoadRunConfig(absl::StrCat(root, "/configs/", name));
    EXPECT_TRUE(c.ok()) << name << ": " << c.status();
    seen += c.ok();
  }
  EXPECT_EQ(seen, 5);
  auto k8s = LoadRunConfig(absl::StrCat(root, "/configs/cluster-k8s.yaml"));
  ASSERT_TRUE(k8s.ok());
  EXPECT_EQ(k8s->bind_host, "0.0.0.0");
  EXPECT_EQ(k8s->learner_host, "viper-learner-0.viper-learner");
}

TEST_F(RunConfigTest, HostWithAPortIsRefusedNamingTheKey) {
  auto c = Parse("learner: {host: \"learner:50070\"}\n");
  ASSERT_FALSE(c.ok());
  EXPECT_THAT(std::string(c.status().message()), HasSubstr("learner.host must be a host name"));
  EXPECT_FALSE(Parse("run: {bind: \"\"}\n").ok());
}

TEST_F(RunConfigTest, EveryValueIsRead) {
  auto c = Parse(
      "run: {name: exp1, dir: /tmp/runs, seed: 7, threads: 2, auth_token: secret, bind: 0.0.0.0}\n"
      "learner: {ranks: 2, updates: 3, steps_per_update: 64, max_policy_lag: 0, checkpoint_every: "
      "2,\n"
      "          keep_checkpoints: 1, port: 6000, metrics_port: 9100, host: learner-0.viper}\n"
      "ppo: {epochs: 2, minibatch_size: 16, clip: 0.1, gamma: 0.95, lambda: 0.9, learning_rate: "
      "3e-5,\n"
      "      normalise_advantages: false, value_fit_epochs: 5, value_fit_learning_rate: 2e-3,\n"
      "      reference_kl_coef: 0.3, baseline: task_mean}\n"
      "actors: {count: 3, envs_per_actor: 8, split: valid_seen, steps_per_version: -1}\n"
      "captioner: {model: runs/cap, port: 6001, max_batch: 4, max_wait_ms: 2, host: 10.0.0.7}\n");
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->bind_host, "0.0.0.0");
  EXPECT_EQ(c->learner_host, "learner-0.viper");
  EXPECT_EQ(c->captioner_host, "10.0.0.7");
  EXPECT_EQ(c->run_dir(), "/tmp/runs/exp1");
  EXPECT_EQ(c->seed, 7u);
  EXPECT_EQ(c->threads, 2);
  EXPECT_EQ(c->auth_token, "secret");
  EXPECT_EQ(c->ranks, 2);
  EXPECT_EQ(c->steps_per_update, 64);
  EXPECT_EQ(c->learner_metrics_port, 9100);
  EXPECT_EQ(c->ppo.minibatch_size, 16);
  EXPECT_DOUBLE_EQ(c->ppo.clip, 0.1);
  EXPECT_DOUBLE_EQ(c->ppo.lambda, 0.9);
  EXPECT_DOUBLE_EQ(c->ppo.learning_rate, 3e-5);
  EXPECT_FALSE(c->ppo.normalise_advantages);
  EXPECT_EQ(c->ppo.value_fit_epochs, 5);
  EXPECT_DOUBLE_EQ(c->ppo.value_fit_learning_rate, 2e-3);
  EXPECT_DOUBLE_EQ(c->ppo.reference_kl_coef, 0.3);
  EXPECT_EQ(c->ppo.baseline, "task_mean");
  EXPECT_EQ(c->actors, 3);
  EXPECT_EQ(c->actor_split, "valid_seen");
  EXPECT_EQ(c->steps_per_version, -1);
  EXPECT_EQ(c->ActorStepsPerVersion(), -1);
  EXPECT_EQ(c->captioner_max_batch, 4);
  const auto fp = c->TrainingFingerprint();
  EXPECT_EQ(fp["ppo"]["clip"], 0.1);
  EXPECT_EQ(fp["ppo"]["reference_kl_coef"], 0.3);  // a resumed run must keep the same penalty
  EXPECT_EQ(fp["learner"]["ranks"], 2);
  EXPECT_EQ(fp["seed"], 7);
}

TEST_F(RunConfigTest, PolicyTemperatureIsReadValidatedAndFingerprinted) {
  EXPECT_DOUBLE_EQ(RunConfig().temperature, 1.0);
  auto c = ParseRunConfig("policy: {base: /m, temperature: 0.5}\n", kSource);
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_DOUBLE_EQ(c->temperature, 0.5);
  EXPECT_EQ(c->TrainingFingerprint()["policy"]["temperature"], 0.5);  // a resumed run keeps it
  for (const char* bad : {"0", "-1", ".nan", ".inf"}) {
    EXPECT_THAT(ErrorOf(absl::StrCat("policy: {base: /m, temperature: ", bad, "}\n")),
                AllOf(HasSubstr(kSource), HasSubstr("policy.temperature")))
        << bad;
  }
}

TEST_F(RunConfigTest, LockstepIsReadValidatedAndFingerprinted) {
  auto c = ParseRunConfig(
      "policy: {base: /m}\nlearner: {lockstep: true, episodes_per_update: 12, max_policy_lag: 0}\n"
      "actors: {count: 3}\n",
      kSource);
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_TRUE(c->lockstep);
  EXPECT_EQ(c->LockstepShare(), 4);
  EXPECT_EQ(c->TrainingFingerprint()["learner"]["lockstep"], true);
  EXPECT_EQ(c->TrainingFingerprint()["learner"]["episodes_per_update"], 12);
  // Off, the fingerprint is what it was before lockstep existed: older runs still resume.
  auto off = ParseRunConfig("policy: {base: /m}\n", kSource);
  ASSERT_TRUE(off.ok()) << off.status();
  EXPECT_FALSE(off->TrainingFingerprint()["learner"].contains("lockstep"));

  EXPECT_THAT(ErrorOf("policy: {base: /m}\nlearner: {lockstep: true, episodes_per_update: 4}\n"),
              HasSubstr("learner.lockstep needs learner.max_policy_lag 0 (it is 1)"));
  for (const char* episodes : {"0", "3", "5"}) {
    EXPECT_THAT(ErrorOf(absl::StrCat("policy: {base: /m}\nlearner: {lockstep: true, max_policy_lag: 0, "
                                     "episodes_per_update: ", episodes, "}\nactors: {count: 2}\n")),
                HasSubstr("positive multiple of actors.count"))
        << episodes;
  }
  EXPECT_THAT(ErrorOf("policy: {base: /m}\nlearner: {episodes_per_update: 4}\n"),
              HasSubstr("learner.episodes_per_update is for learner.lockstep: true"));
  EXPECT_THAT(ErrorOf("policy: {base: /m}\nlearner: {lockstep: maybe}\n"),
              HasSubstr("learner.lockstep has the wrong type"));
}

TEST_F(RunConfigTest, AuthTokenFallsBackToTheEnvironment) {
  ::setenv("VIPER_AUTH_TOKEN", "from-env", 1);
  auto c = Parse("");
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->auth_token, "from-env");
  auto file = Parse("run: {auth_token: from-file}\n");
  ASSERT_TRUE(file.ok()) << file.status();
  EXPECT_EQ(file->auth_token, "from-file");
  ::unsetenv("VIPER_AUTH_TOKEN");
}

TEST_F(RunConfigTest, ErrorsNameTheKeyAndTheSource) {
  EXPECT_THAT(ErrorOf(std::string(kBase) + "trainer: {epochs: 2}\n"),
              AllOf(HasSubstr(kSource), HasSubstr("unknown section \"trainer\"")));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "ppo: {clipp: 0.1}\n"),
              AllOf(HasSubstr(kSource), HasSubstr("ppo.clipp")));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "ppo: {epochs: many}\n"),
              AllOf(HasSubstr(kSource), HasSubstr("ppo.epochs"), HasSubstr("wrong type")));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "learner: {ranks: [1, 2]}\n"),
              AllOf(HasSubstr(kSource), HasSubstr("learner.ranks"), HasSubstr("wrong type")));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "ppo: {clip: 0}\n"),
              AllOf(HasSubstr(kSource), HasSubstr("ppo.clip")));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "ppo: {gamma: 1.5}\n"),
              AllOf(HasSubstr(kSource), HasSubstr("ppo.gamma")));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "ppo: {value_fit_epochs: -1}\n"),
              AllOf(HasSubstr(kSource), HasSubstr("ppo.value_fit_epochs")));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "ppo: {value_fit_learning_rate: 0}\n"),
              AllOf(HasSubstr(kSource), HasSubstr("ppo.value_fit_learning_rate")));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "ppo: {reference_kl_coef: -0.1}\n"),
              AllOf(HasSubstr(kSource), HasSubstr("ppo.reference_kl_coef")));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "ppo: {baseline: median}\n"),
              AllOf(HasSubstr(kSource), HasSubstr("ppo.baseline"), HasSubstr("median")));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "ppo: {reference_kl_coef: .nan}\n"),
              AllOf(HasSubstr(kSource), HasSubstr("ppo.reference_kl_coef")));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "learner: {ranks: 0}\n"),
              AllOf(HasSubstr(kSource), HasSubstr("learner.ranks")));
  EXPECT_THAT(ErrorOf("policy: {base: /m, perception: video}\n"),
              AllOf(HasSubstr(kSource), HasSubstr("policy.perception")));
  EXPECT_THAT(ErrorOf("policy: {base: /m, normalisation: max}\n"),
              AllOf(HasSubstr(kSource), HasSubstr("policy.normalisation")));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "run: {name: a/b}\n"),
              AllOf(HasSubstr(kSource), HasSubstr("run.name")));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "ppo: 3\n"),
              AllOf(HasSubstr(kSource), HasSubstr("ppo must be a mapping")));
  EXPECT_THAT(ErrorOf("- a\n- b\n"), HasSubstr(kSource));
  EXPECT_THAT(ErrorOf("ppo: [\n"), AllOf(HasSubstr(kSource), HasSubstr("invalid YAML")));
  // policy.base has no default.
  EXPECT_THAT(ErrorOf(""), AllOf(HasSubstr(kSource), HasSubstr("policy.base")));
}

TEST_F(RunConfigTest, EnvSectionIsHonoured) {
  auto c = Parse(
      "env:\n  episode_cap: 12\n  image_size: 64\n  render: false\n  data_version: \"2.1.3\"\n");
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->env.episode_cap, 12);
  EXPECT_EQ(c->env.image_size, 64);
  EXPECT_FALSE(c->env.render);
  EXPECT_EQ(c->env.data_version, env::DataVersion::k2_1_3);
  EXPECT_THAT(ErrorOf(std::string(kBase) + "env: {frames: 3}\n"),
              AllOf(HasSubstr(kSource), HasSubstr("env.frames")));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "env: {episode_cap: 0}\n"),
              AllOf(HasSubstr(kSource), HasSubstr("episode_cap")));
}

TEST_F(RunConfigTest, ActorStepsPerVersion) {
  // 0 (the default): ceil(steps_per_update / actors), at least 1.
  RunConfig c;  // 400 steps per update, 2 actors
  EXPECT_EQ(c.ActorStepsPerVersion(), 200);
  c.actors = 3;  // 133.3 rounds up
  EXPECT_EQ(c.ActorStepsPerVersion(), 134);
  c.steps_per_update = 100;
  c.actors = 8;  // 12.5
  EXPECT_EQ(c.ActorStepsPerVersion(), 13);
  c.actors = 0;  // no actors: treated as one
  EXPECT_EQ(c.ActorStepsPerVersion(), 100);
  c.steps_per_update = 1;
  c.actors = 256;
  EXPECT_EQ(c.ActorStepsPerVersion(), 1);  // never 0
  c.steps_per_version = 50;
  EXPECT_EQ(c.ActorStepsPerVersion(), 50);
  c.steps_per_version = -1;
  EXPECT_EQ(c.ActorStepsPerVersion(), -1);
  auto parsed = Parse("actors: {steps_per_version: 77}\n");
  ASSERT_TRUE(parsed.ok()) << parsed.status();
  EXPECT_EQ(parsed->ActorStepsPerVersion(), 77);
}

// The GPU keys: read, defaulted to the CPU, and refused with the key named when bad or when the
// NCCL backend is asked for without a CUDA device.
TEST_F(RunConfigTest, DeviceDtypeAndBackend) {
  auto defaults = Parse("");
  ASSERT_TRUE(defaults.ok()) << defaults.status();
  EXPECT_EQ(defaults->device, "cpu");
  EXPECT_EQ(defaults->dtype, "float32");
  EXPECT_EQ(defaults->learner_backend, "gloo");
  EXPECT_EQ(defaults->captioner_device, "cpu");
  auto gpu = Parse(
      "  device: cuda:1\n  dtype: bfloat16\nlearner:\n  backend: nccl\ncaptioner:\n  device: "
      "cuda\n");
  ASSERT_TRUE(gpu.ok()) << gpu.status();
  EXPECT_EQ(gpu->device, "cuda:1");
  EXPECT_EQ(gpu->dtype, "bfloat16");
  EXPECT_EQ(gpu->learner_backend, "nccl");
  EXPECT_EQ(gpu->captioner_device, "cuda");
  EXPECT_THAT(ErrorOf(std::string(kBase) + "  device: tpu\n"),
              AllOf(HasSubstr(kSource), HasSubstr("policy.device 'tpu'")));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "  dtype: float64\n"),
              HasSubstr("policy.dtype 'float64'"));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "learner:\n  backend: mpi\n"),
              HasSubstr("learner.backend: collective backend 'mpi'"));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "learner:\n  backend: nccl\n"),
              HasSubstr("learner.backend nccl needs policy.device cuda"));
  EXPECT_THAT(ErrorOf(std::string(kBase) + "captioner:\n  device: gpu0\n"),
              HasSubstr("captioner.device 'gpu0'"));
}

TEST_F(RunConfigTest, LoadRunConfigNamesTheFile) {
  const std::string path =
      ::testing::TempDir() + "/viper_run_config_" + std::to_string(::getpid()) + ".yaml";
  {
    std::ofstream f(path);
    f << kBase << "ppo: {bogus: 1}\n";
  }
  auto bad = LoadRunConfig(path);
  ASSERT_FALSE(bad.ok());
  EXPECT_THAT(std::string(bad.status().message()), AllOf(HasSubstr(path), HasSubstr("ppo.bogus")));
  {
    std::ofstream f(path);
    f << kBase << "learner: {updates: 9}\n";
  }
  auto good = LoadRunConfig(path);
  ASSERT_TRUE(good.ok()) << good.status();
  EXPECT_EQ(good->updates, 9);
  std::remove(path.c_str());
  EXPECT_FALSE(LoadRunConfig(path + ".missing").ok());
}

}  // namespace
}  // namespace viper::config
