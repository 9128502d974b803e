// What every `viper` subcommand shares: its argument vector, parse-or-exit and the exit code of
// an error, and the flags several commands take (environment, torch threads, the caption
// server's batching). The benchmarks (bench/) use these too, so they sit below both.
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "captioner_service/caption_server.h"
#include "common/cli_args.h"
#include "common/tls_options.h"
#include "env/env_options.h"

namespace viper::cli {

using Args = std::vector<std::string>;

// Shared environment flags: --config, --seed, --episode-cap, --image-size, --data-version.
void AddEnvFlags(ArgParser& parser);
absl::StatusOr<env::EnvOptions> EnvOptionsFromFlags(const ArgParser& parser);

// --threads (default 1: tiny models gain nothing from more, and spin-waiting threads collapse on
// a busy machine) and applying it to torch's intra-op pool; the policy commands share both.
void AddThreadsFlag(ArgParser& parser);
void ApplyThreadsFlag(const ArgParser& parser);

// The caption server's batching flags (--max-batch, --max-wait-ms, --queue, --cache), shared by
// `captioner serve` and `bench captioner`.
void AddCaptionServerFlags(ArgParser& parser);
absl::StatusOr<captioner_service::CaptionServerOptions> CaptionServerOptionsFromFlags(const ArgParser& parser);

// A serve command's TLS flags (--tls-ca-file, --tls-cert-file, --tls-key-file, --tls-mutual), the
// flag form of the config's tls: section; a client command's also take --tls-server-name.
void AddTlsFlags(ArgParser& parser, bool client);
absl::StatusOr<TlsOptions> TlsOptionsFromFlags(const ArgParser& parser, bool client);

// Parses; prints usage on --help (returns 0 via *exit_code) or the error (exit code 2).
bool ParseOrExit(ArgParser& parser, const Args& args, int* exit_code);
// Prints the error; returns 2 for bad input (invalid argument, out of range, not found), else 1.
int Fail(const absl::Status& status);

}  // namespace viper::cli
