// The run config's `tls:` section: what it turns on, and each inconsistency named by its key.
#include "common/tls_options.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "yaml-cpp/yaml.h"

namespace viper {
namespace {

using ::testing::HasSubstr;

absl::StatusOr<TlsOptions> Parse(const std::string& yaml) {
  return ParseTlsSection(YAML::Load(yaml), "run.yaml");
}

TEST(TlsOptionsTest, NoSectionIsPlaintext) {
  absl::StatusOr<TlsOptions> tls = Parse("run: {name: x}");
  ASSERT_TRUE(tls.ok()) << tls.status();
  EXPECT_FALSE(tls->enabled());
  EXPECT_FALSE(tls->bind_actor_ids);
}

TEST(TlsOptionsTest, EveryKeyIsRead) {
  absl::StatusOr<TlsOptions> tls = Parse(
      "tls: {ca_file: ca.pem, cert_file: c.pem, key_file: c.key, mutual: true, server_name: "
      "learner.viper, "
      "bind_actor_ids: true}");
  ASSERT_TRUE(tls.ok()) << tls.status();
  EXPECT_TRUE(tls->enabled());
  EXPECT_EQ(tls->ca_file, "ca.pem");
  EXPECT_EQ(tls->cert_file, "c.pem");
  EXPECT_EQ(tls->key_file, "c.key");
  EXPECT_TRUE(tls->mutual);
  EXPECT_EQ(tls->server_name, "learner.viper");
  EXPECT_TRUE(tls->bind_actor_ids);
}

TEST(TlsOptionsTest, InconsistentSectionsAreRefusedNamingTheKey) {
  EXPECT_THAT(
      std::string(Parse("tls: {ca_file: ca.pem, mutual: true, bind: true}").status().message()),
      HasSubstr("run.yaml: unknown key tls.bind (known: ca_file"));
  EXPECT_THAT(std::string(Parse("tls: {ca_file: ca.pem, mutual: maybe}").status().message()),
              HasSubstr("tls.mutual must be true or false"));
  EXPECT_THAT(std::string(Parse("tls: {ca_file: ca.pem, cert_file: c.pem}").status().message()),
              HasSubstr("tls.cert_file and tls.key_file go together"));
  EXPECT_THAT(std::string(Parse("tls: {cert_file: c.pem, key_file: c.key}").status().message()),
              HasSubstr("tls.ca_file is empty, so TLS is off"));
  // Actors are told apart by client certificates, which only mutual TLS asks for.
  EXPECT_THAT(
      std::string(
          Parse("tls: {ca_file: ca.pem, cert_file: c.pem, key_file: c.key, bind_actor_ids: true}")
              .status()
              .message()),
      HasSubstr("tls.bind_actor_ids needs tls.mutual: true"));
  EXPECT_THAT(std::string(Parse("tls: [ca.pem]").status().message()),
              HasSubstr("tls must be a mapping"));
}

}  // namespace
}  // namespace viper
