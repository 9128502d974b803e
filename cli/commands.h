// Subcommands of the `viper` binary. Each takes the arguments after its words and returns the
// process exit code; errors are printed to stderr naming the problem.
#pragma once

#include <sys/types.h>

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/cli_args.h"
#include "env/env_options.h"

namespace viper::cli {

using Args = std::vector<std::string>;

int EnvStats(const Args& args);
int EnvPlay(const Args& args);
int EnvServe(const Args& args);
int EnvContactSheet(const Args& args);
int Expert(const Args& args);
int BenchEnv(const Args& args);
int BenchScorer(const Args& args);
int BenchFlorence(const Args& args);
int CaptionLoadTest(const Args& args);
int CaptionerTrain(const Args& args);
int CaptionerEval(const Args& args);
int Caption(const Args& args);
int CaptionerProbe(const Args& args);
int CaptionerServe(const Args& args);
int BenchCaptioner(const Args& args);
int PolicyInit(const Args& args);
int LearnerBc(const Args& args);
int Eval(const Args& args);
int LearnerPpo(const Args& args);
int LearnerAudit(const Args& args);
int Actor(const Args& args);
int Cluster(const Args& args);
int BenchSystem(const Args& args);
int Explain(const Args& args);

// Starts this binary (/proc/self/exe) with `argv` in its own process group, stdout and stderr
// appended to `output_path`; returns the child's pid (-1 if fork failed).
pid_t SpawnViper(const std::vector<std::string>& argv, const std::string& output_path);

// Shared environment flags: --config, --seed, --episode-cap, --image-size, --data-version.
void AddEnvFlags(ArgParser& parser);
absl::StatusOr<env::EnvOptions> EnvOptionsFromFlags(const ArgParser& parser);

// --threads (default 1: tiny models gain nothing from more, and spin-waiting threads collapse on
// a busy machine) and applying it to torch's intra-op pool; the policy commands share both.
void AddThreadsFlag(ArgParser& parser);
void ApplyThreadsFlag(const ArgParser& parser);

// Parses; prints usage on --help (returns 0 via *exit_code) or the error (exit code 2).
bool ParseOrExit(ArgParser& parser, const Args& args, int* exit_code);
int Fail(const absl::Status& status);

}  // namespace viper::cli
