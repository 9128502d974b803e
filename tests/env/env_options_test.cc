#include "env/env_options.h"

#include "gtest/gtest.h"

namespace viper::env {
namespace {

TEST(EnvOptionsTest, ParsesEnvSection) {
  auto o = ParseEnvOptions("env:\n  episode_cap: 40\n  image_size: 96\n  data_version: '2.1.3'\n  seed: 7\n  render: false\n",
                           "test.yaml");
  ASSERT_TRUE(o.ok()) << o.status();
  EXPECT_EQ(o->episode_cap, 40);
  EXPECT_EQ(o->image_size, 96);
  EXPECT_EQ(o->data_version, DataVersion::k2_1_3);
  EXPECT_EQ(o->seed, 7u);
  EXPECT_FALSE(o->render);
  auto d = ParseEnvOptions("other: 1\n", "x.yaml");
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(d->episode_cap, 30);
}

TEST(EnvOptionsTest, ParsesWhereEnvironmentsComeFrom) {
  auto o = ParseEnvOptions("env:\n  backend: alfworld\n  data: /data/alfworld\n  auth_token_file: t\n", "a.yaml");
  ASSERT_TRUE(o.ok()) << o.status();
  EXPECT_EQ(o->source.backend, EnvBackend::kAlfworld);
  EXPECT_EQ(o->source.data, "/data/alfworld");
  EXPECT_EQ(o->source.auth_token_file, "t");
  EXPECT_TRUE(o->source.remote());
  auto builtin = ParseEnvOptions("env:\n  address: 'envs:50051'\n", "b.yaml");
  ASSERT_TRUE(builtin.ok()) << builtin.status();
  EXPECT_EQ(builtin->source.backend, EnvBackend::kBuiltin);
  EXPECT_TRUE(builtin->source.remote());
  EXPECT_FALSE(ParseEnvOptions("env:\n  seed: 3\n", "c.yaml")->source.remote());
}

TEST(EnvOptionsTest, BadConfigNamesFileAndKey) {
  struct Case { const char* yaml; const char* needle; };
  for (const Case& c : {Case{"env:\n  episode_cap: many\n", "env.episode_cap"},
                        Case{"env:\n  episode_cap: 0\n", "episode_cap"},
                        Case{"env:\n  image_size: 5000\n", "image_size"},
                        Case{"env:\n  seed: -3\n", "env.seed"},
                        Case{"env:\n  data_version: '9.9'\n", "9.9"},
                        Case{"env:\n  colour: red\n", "unknown key env.colour"},
                        Case{"env: [1, 2\n", "invalid YAML"},
                        Case{"env: 3\n", "'env' must be a mapping"},
                        Case{"env:\n  render: maybe\n", "env.render"},
                        Case{"env:\n  backend: thor\n", "unknown env backend 'thor'"},
                        Case{"env:\n  backend: alfworld\n", "needs data"},
                        Case{"env:\n  data: /games\n  address: 'h:1'\n", "exclude each other"}}) {
    auto o = ParseEnvOptions(c.yaml, "cfg.yaml");
    ASSERT_FALSE(o.ok()) << c.yaml;
    EXPECT_EQ(o.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_NE(o.status().message().find("cfg.yaml"), absl::string_view::npos) << o.status();
    EXPECT_NE(o.status().message().find(c.needle), absl::string_view::npos) << o.status();
  }
  EXPECT_EQ(LoadEnvOptions("/no/such/file.yaml").status().code(), absl::StatusCode::kNotFound);
}

}  // namespace
}  // namespace viper::env
