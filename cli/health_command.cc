// viper health: one Health call to a learner, captioner or env service, as a client of the run
// would make it (bearer token, TLS from flags or a run config's tls: section). Prints the answer
// as JSON and exits 0 when the service is serving; otherwise the reason (a TLS problem by name)
// and exit 1. Kubernetes can run it as an exec probe where its own gRPC probe cannot speak TLS.
#include <iostream>
#include <memory>
#include <optional>
#include <string>

#include "absl/strings/str_cat.h"
#include "absl/strings/strip.h"
#include "cli/commands.h"
#include "common/file_io.h"
#include "common/status_macros.h"
#include "common/grpc/grpc_auth.h"
#include "common/grpc/tls.h"
#include "config/run_config.h"
#include "google/protobuf/util/json_util.h"
#include "grpcpp/create_channel.h"
#include "proto/captioner.grpc.pb.h"
#include "proto/env.grpc.pb.h"
#include "proto/learner.grpc.pb.h"

namespace viper::cli {
namespace {

struct HealthCall {
  std::shared_ptr<grpc::Channel> channel;
  std::string token;
  absl::Duration timeout;
};

// The service's Health answer as JSON, or the call's error.
template <typename Service, typename Request, typename Response>
absl::StatusOr<std::string> CallHealth(const HealthCall& call) {
  auto stub = Service::NewStub(call.channel);
  grpc::ClientContext context;
  context.set_deadline(absl::ToChronoTime(absl::Now() + call.timeout));
  AttachBearerToken(&context, call.token);
  Response response;
  const grpc::Status status = stub->Health(&context, Request(), &response);
  if (!status.ok()) {
    return absl::Status(static_cast<absl::StatusCode>(status.error_code()), status.error_message());
  }
  if (!response.serving()) return absl::UnavailableError("the service answers but is not serving (shutting down)");
  std::string json;
  google::protobuf::util::JsonPrintOptions options;
  options.always_print_primitive_fields = true;
  (void)google::protobuf::util::MessageToJsonString(response, &json, options);
  return json;
}

absl::StatusOr<std::string> TokenFrom(const std::string& path, const config::RunConfig* run) {
  if (path.empty()) return run != nullptr ? run->auth_token : std::string();
  VIPER_ASSIGN_OR_RETURN(std::string text, ReadTextFile(path));
  return std::string(absl::StripAsciiWhitespace(text.substr(0, text.find('\n'))));
}

}  // namespace

int Health(const Args& args) {
  ArgParser p("health",
              "Calls the Health RPC of a learner, captioner or env service and prints the answer "
              "(exit 0 when serving, 1 otherwise, with the reason).");
  p.AddRequired("service", "learner, captioner or env");
  p.AddRequired("target", "host:port of the service");
  p.AddString("config", "", "a run config: its tls: section and run.auth_token are used");
  p.AddString("auth-token-file", "", "file holding the bearer token (instead of the config's)");
  p.AddDouble("timeout-s", 5, "deadline of the call");
  AddTlsFlags(p, /*client=*/true);
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  std::optional<config::RunConfig> run;
  if (!p.GetString("config").empty()) {
    absl::StatusOr<config::RunConfig> loaded = config::LoadRunConfig(p.GetString("config"));
    if (!loaded.ok()) return Fail(loaded.status());
    run = *std::move(loaded);
  }
  absl::StatusOr<TlsOptions> tls = TlsOptionsFromFlags(p, /*client=*/true);
  if (!tls.ok()) return Fail(tls.status());
  if (run.has_value() && !tls->enabled()) tls = run->tls;
  absl::StatusOr<ChannelSecurity> security = ChannelSecurity::Load(*tls);
  if (!security.ok()) return Fail(security.status());
  absl::StatusOr<std::string> token = TokenFrom(p.GetString("auth-token-file"), run ? &*run : nullptr);
  if (!token.ok()) return Fail(token.status());
  const std::string target = p.GetString("target");
  grpc::ChannelArguments channel_args;
  security->ApplyTo(&channel_args);
  HealthCall call{grpc::CreateCustomChannel(target, security->credentials(), channel_args), *token,
                  absl::Seconds(p.GetDouble("timeout-s"))};
  const std::string service = p.GetString("service");
  absl::StatusOr<std::string> answer;
  if (service == "learner") {
    answer = CallHealth<learner::v1::LearnerService, learner::v1::HealthRequest, learner::v1::HealthResponse>(call);
  } else if (service == "captioner") {
    answer = CallHealth<captioner::v1::CaptionerService, captioner::v1::HealthRequest,
                        captioner::v1::HealthResponse>(call);
  } else if (service == "env") {
    answer = CallHealth<env::v1::EnvService, env::v1::HealthRequest, env::v1::HealthResponse>(call);
  } else {
    return Fail(absl::InvalidArgumentError(
        absl::StrCat("--service is \"", service, "\"; expected learner, captioner or env")));
  }
  if (!answer.ok()) {
    const absl::Status refined = security->DiagnoserFor(target)->Refine(answer.status());
    std::cerr << "viper health: " << service << " at " << target << ": " << refined.message() << std::endl;
    return 1;
  }
  std::cout << *answer << std::endl;
  return 0;
}

}  // namespace viper::cli
