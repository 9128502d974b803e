#include <algorithm>
#include <cstdio>
#include <iostream>

#include <torch/torch.h>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "cli/flags/command_flags.h"

namespace viper::cli {

void AddThreadsFlag(ArgParser& parser) {
  parser.AddInt("threads", 1, "torch threads (1: tiny models gain nothing from more, and spin-waiting threads collapse on a busy machine)");
}

void ApplyThreadsFlag(const ArgParser& parser) {
  torch::set_num_threads(static_cast<int>(std::max<int64_t>(1, parser.GetInt("threads"))));
}

void AddEnvFlags(ArgParser& parser) {
  parser.AddString("config", "", "YAML config file (its env: section)");
  parser.AddString("seed", "", "game generation seed (non-negative integer; default 20250101)");
  parser.AddInt("episode-cap", 0, "steps per episode before it ends (default 30)");
  parser.AddInt("image-size", 0, "frame width and height in pixels (default 300)");
  parser.AddString("data-version", "", "ALFWorld grammar: 2.1.1 (put O in/on R) or 2.1.3 (move O to R)");
  parser.AddString("env-backend", "", "builtin (default) or alfworld (ALFWorld's own engine)");
  parser.AddString("env-data", "", "alfworld backend: the ALFWorld data folder (holding json_2.1.1/)");
  parser.AddString("env-address", "", "host:port of a running EnvService (viper env serve)");
  parser.AddString("env-token-file", "", "bearer token file of that EnvService");
}

absl::StatusOr<env::EnvOptions> EnvOptionsFromFlags(const ArgParser& parser) {
  env::EnvOptions options;
  if (!parser.GetString("config").empty()) {
    auto loaded = env::LoadEnvOptions(parser.GetString("config"));
    if (!loaded.ok()) return loaded.status();
    options = *loaded;
  }
  if (parser.IsSet("seed")) {
    const std::string& s = parser.GetString("seed");
    uint64_t seed = 0;
    if (s.empty() || s[0] == '-' || !absl::SimpleAtoi(s, &seed)) {
      return absl::InvalidArgumentError(absl::StrCat("--seed must be a non-negative integer, got '", s, "'"));
    }
    options.seed = seed;
  }
  if (parser.IsSet("episode-cap")) options.episode_cap = static_cast<int>(parser.GetInt("episode-cap"));
  if (parser.IsSet("image-size")) options.image_size = static_cast<int>(parser.GetInt("image-size"));
  if (parser.IsSet("data-version")) {
    auto v = env::ParseDataVersion(parser.GetString("data-version"));
    if (!v.ok()) return v.status();
    options.data_version = *v;
  }
  if (parser.IsSet("env-backend")) {
    auto b = env::ParseEnvBackend(parser.GetString("env-backend"));
    if (!b.ok()) return b.status();
    options.source.backend = *b;
  }
  if (parser.IsSet("env-data")) options.source.data = parser.GetString("env-data");
  if (parser.IsSet("env-address")) options.source.address = parser.GetString("env-address");
  if (parser.IsSet("env-token-file")) options.source.auth_token_file = parser.GetString("env-token-file");
  if (absl::Status s = options.source.Validate(); !s.ok()) return s;
  if (absl::Status s = options.Validate(); !s.ok()) return s;
  return options;
}

void AddCaptionServerFlags(ArgParser& p) {
  p.AddInt("max-batch", 16, "images per model call");
  p.AddInt("max-wait-ms", 8, "wait after the first queued image before running a partial batch (8: 16 closed-loop clients refill a batch within it on 2 busy cores; 3 ms left batches part-empty)");
  p.AddInt("queue", 256, "queued images before RESOURCE_EXHAUSTED");
  p.AddInt("cache", 16384, "captions kept in the LRU cache (0 = off)");
}

absl::StatusOr<captioner_service::CaptionServerOptions> CaptionServerOptionsFromFlags(const ArgParser& p) {
  captioner_service::CaptionServerOptions o;
  o.max_batch = static_cast<int>(p.GetInt("max-batch"));
  o.max_wait = absl::Milliseconds(p.GetInt("max-wait-ms"));
  o.max_queued_images = static_cast<int>(p.GetInt("queue"));
  o.cache_capacity = static_cast<size_t>(std::max<int64_t>(0, p.GetInt("cache")));
  if (absl::Status s = o.Validate(); !s.ok()) return s;
  return o;
}

void AddTlsFlags(ArgParser& parser, bool client) {
  parser.AddString("tls-ca-file", "", "PEM CA file: turns TLS on (empty: plaintext, for loopback development)");
  parser.AddString("tls-cert-file", "", client ? "PEM client certificate (for servers with --tls-mutual)"
                                               : "PEM certificate chain this server presents");
  parser.AddString("tls-key-file", "", "PEM private key of --tls-cert-file");
  if (client) {
    parser.AddString("tls-server-name", "", "the name the server's certificate must carry (default: the target's host)");
  } else {
    parser.AddBool("tls-mutual", "require client certificates signed by --tls-ca-file");
  }
}

absl::StatusOr<TlsOptions> TlsOptionsFromFlags(const ArgParser& parser, bool client) {
  TlsOptions tls;
  tls.ca_file = parser.GetString("tls-ca-file");
  tls.cert_file = parser.GetString("tls-cert-file");
  tls.key_file = parser.GetString("tls-key-file");
  if (client) {
    tls.server_name = parser.GetString("tls-server-name");
  } else {
    tls.mutual = parser.GetBool("tls-mutual");
  }
  if (absl::Status s = tls.Validate(); !s.ok()) {
    // The flags' names, not the config's.
    std::string message(s.message());
    for (const char* key : {"ca_file", "cert_file", "key_file", "mutual", "server_name"}) {
      std::string flag = std::string("--tls-") + key;
      for (char& ch : flag) if (ch == '_') ch = '-';
      for (size_t at; (at = message.find(std::string("tls.") + key)) != std::string::npos;) {
        message.replace(at, 4 + std::string(key).size(), flag);
      }
    }
    return absl::InvalidArgumentError(message);
  }
  return tls;
}

bool ParseOrExit(ArgParser& parser, const Args& args, int* exit_code) {
  absl::Status s = parser.Parse(args);
  if (!s.ok()) {
    std::fprintf(stderr, "viper: %s\n", std::string(s.message()).c_str());
    *exit_code = 2;
    return false;
  }
  if (parser.help_requested()) {
    std::cout << parser.Usage();
    *exit_code = 0;
    return false;
  }
  return true;
}

int Fail(const absl::Status& status) {
  std::fprintf(stderr, "viper: %s\n", std::string(status.message()).c_str());
  return status.code() == absl::StatusCode::kInvalidArgument || status.code() == absl::StatusCode::kOutOfRange ||
                 status.code() == absl::StatusCode::kNotFound
             ? 2
             : 1;
}

}  // namespace viper::cli
