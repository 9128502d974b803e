// Subcommands of the `viper` binary. Each takes the arguments after its words and returns the
// process exit code; errors are printed to stderr naming the problem.
#pragma once

#include <string>
#include <vector>

#include "cli/flags/command_flags.h"

namespace viper::cli {

int EnvStats(const Args& args);
int EnvPlay(const Args& args);
int EnvServe(const Args& args);
int EnvDiff(const Args& args);
int EnvExport(const Args& args);
int Curves(const Args& args);
int EnvSceneStats(const Args& args);
int EnvContactSheet(const Args& args);
int Expert(const Args& args);
int CaptionerTrain(const Args& args);
int CaptionerEval(const Args& args);
int Caption(const Args& args);
int CaptionerProbe(const Args& args);
int CaptionerServe(const Args& args);
int PolicyInit(const Args& args);
int LearnerBc(const Args& args);
int Eval(const Args& args);
int LearnerPpo(const Args& args);
int LearnerAudit(const Args& args);
int Health(const Args& args);
int Actor(const Args& args);
int Cluster(const Args& args);
int Explain(const Args& args);

}  // namespace viper::cli
