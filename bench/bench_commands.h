// `viper bench ...` and `viper caption-load-test`: the benchmarks, each printing JSON. Entry points
// of the `viper` binary, called with the arguments after their words; they return the exit code.
#pragma once

#include "cli/flags/command_flags.h"

namespace viper::bench {

// What every command shares (cli/flags/command_flags.h), by its short name.
using cli::AddCaptionServerFlags;
using cli::AddEnvFlags;
using cli::AddThreadsFlag;
using cli::ApplyThreadsFlag;
using cli::Args;
using cli::CaptionServerOptionsFromFlags;
using cli::EnvOptionsFromFlags;
using cli::Fail;
using cli::ParseOrExit;

int BenchAlfred(const Args& args);     // built-in vs real ALFWorld engine on real games
int BenchEnv(const Args& args);        // environment steps/s, batched and threaded
int BenchScorer(const Args& args);     // the action scorer (naive, shared-prefix, trie) and PPO's update
int BenchFlorence(const Args& args);   // Florence-2-shaped captioning at several batch sizes
int BenchCaptioner(const Args& args);  // the trained captioner in process and through the service
int CaptionLoadTest(const Args& args); // the caption service under many concurrent clients
int BenchSystem(const Args& args);
int BenchIntake(const Args& args);     // many synthetic actors and watchers against one learner process     // a whole local cluster run: episodes/s, update times, RSS

}  // namespace viper::bench
