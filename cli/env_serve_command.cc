// `viper env serve`: EnvService in its own process, until SIGINT or SIGTERM.
#include <pthread.h>
#include <signal.h>

#include <chrono>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "absl/strings/strip.h"
#include "cli/commands.h"
#include "env/service/env_service.h"
#include "env/service/env_source.h"
#include <unistd.h>
#include <vector>

namespace viper::cli {
namespace {

absl::StatusOr<std::string> ReadTokenFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open --auth-token-file ", path));
  std::stringstream ss;
  ss << in.rdbuf();
  // Files written by `echo` end in a newline that is not part of the token.
  std::string token(absl::StripAsciiWhitespace(ss.str()));
  if (token.empty()) {
    return absl::InvalidArgumentError(absl::StrCat("--auth-token-file ", path, " is empty"));
  }
  return token;
}

std::string HostPort(const std::string& host, int port) {
  // IPv6 literals need brackets before the port.
  if (host.find(':') != std::string::npos && host.front() != '[') {
    return absl::StrCat("[", host, "]:", port);
  }
  return absl::StrCat(host, ":", port);
}

// The alfworld backend is a Python process (ALFWorld's engine is Python): this process becomes it.
int ExecAlfworldService(const ArgParser& p, const std::string& address, int64_t port) {
  if (p.GetString("data").empty()) {
    return Fail(absl::InvalidArgumentError("--backend alfworld needs --data DIR (the ALFWorld data folder)"));
  }
  const std::string python = env::AlfworldPython();
  if (access(python.c_str(), X_OK) != 0) {
    return Fail(absl::FailedPreconditionError(absl::StrCat(
        "the ALFWorld engine's python ", python,
        " is missing: run scripts/install_deps.sh (or set VIPER_ALFWORLD_PYTHON)")));
  }
  std::vector<std::string> argv = {python, env::AlfworldServiceScript(), "--data", p.GetString("data"),
                                   "--address", HostPort(address, static_cast<int>(port)),
                                   "--max-sessions", absl::StrCat(p.GetInt("max-sessions"))};
  if (!p.GetString("auth-token-file").empty()) {
    argv.push_back("--auth-token-file");
    argv.push_back(p.GetString("auth-token-file"));
  }
  if (!p.GetString("port-file").empty()) {
    argv.push_back("--port-file");
    argv.push_back(p.GetString("port-file"));
  }
  for (const char* flag : {"tls-ca-file", "tls-cert-file", "tls-key-file"}) {
    if (!p.GetString(flag).empty()) argv.insert(argv.end(), {absl::StrCat("--", flag), p.GetString(flag)});
  }
  if (p.GetBool("tls-mutual")) argv.push_back("--tls-mutual");
  std::vector<char*> raw;
  for (std::string& a : argv) raw.push_back(a.data());
  raw.push_back(nullptr);
  std::fflush(stdout);
  execv(python.c_str(), raw.data());
  return Fail(absl::InternalError(absl::StrCat("cannot run ", python, ": ", strerror(errno))));
}

}  // namespace

int EnvServe(const Args& args) {
  ArgParser p("env serve",
              "Serves household environments over gRPC (EnvService: batched Reset/Step) until "
              "SIGINT or SIGTERM, then finishes in-flight calls and exits 0.");
  p.AddInt("port", -1, "TCP port to listen on (0: pick a free one; required)");
  p.AddString("address", "127.0.0.1", "address to bind (0.0.0.0 or :: for all interfaces)");
  p.AddString("auth-token-file", "",
              "file holding a shared token; clients must send 'authorization: Bearer <token>'");
  p.AddInt("max-sessions", env::EnvServiceOptions().max_sessions,
           "sessions held at once (each holds up to 256 envs)");
  p.AddString("backend", "builtin",
              "builtin (this process's engine) or alfworld (ALFWorld's own engine, a Python process)");
  p.AddString("data", "", "alfworld: the ALFWorld data folder (holding json_2.1.1/<split>/)");
  p.AddString("port-file", "", "write the bound port to this file once listening");
  AddTlsFlags(p, /*client=*/false);
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  const int64_t port = p.GetInt("port");
  if (!p.IsSet("port")) return Fail(absl::InvalidArgumentError("--port is required"));
  if (port < 0 || port > 65535) {
    return Fail(absl::InvalidArgumentError(absl::StrCat("--port must be in 0..65535, got ", port)));
  }
  const int64_t max_sessions = p.GetInt("max-sessions");
  if (max_sessions < 1 || max_sessions > 100000) {
    return Fail(absl::InvalidArgumentError(
        absl::StrCat("--max-sessions must be in 1..100000, got ", max_sessions)));
  }
  const std::string& address = p.GetString("address");
  if (address.empty()) return Fail(absl::InvalidArgumentError("--address is empty"));
  absl::StatusOr<env::EnvBackend> backend = env::ParseEnvBackend(p.GetString("backend"));
  if (!backend.ok()) return Fail(backend.status());
  if (*backend == env::EnvBackend::kAlfworld) return ExecAlfworldService(p, address, port);
  if (!p.GetString("data").empty()) {
    return Fail(absl::InvalidArgumentError("--data is read by --backend alfworld only"));
  }

  env::EnvServiceOptions options;
  options.max_sessions = static_cast<int>(max_sessions);
  if (!p.GetString("auth-token-file").empty()) {
    absl::StatusOr<std::string> token = ReadTokenFile(p.GetString("auth-token-file"));
    if (!token.ok()) return Fail(token.status());
    options.auth_token = *std::move(token);
  }
  absl::StatusOr<TlsOptions> tls = TlsOptionsFromFlags(p, /*client=*/false);
  if (!tls.ok()) return Fail(tls.status());
  options.tls = *std::move(tls);
  if (absl::Status s = options.Validate(); !s.ok()) return Fail(s);

  // Blocked before gRPC starts its threads, so they inherit the mask and only sigwait sees them.
  sigset_t stop_signals;
  sigemptyset(&stop_signals);
  sigaddset(&stop_signals, SIGINT);
  sigaddset(&stop_signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);

  env::EnvServiceImpl service(options);
  int bound_port = 0;
  absl::StatusOr<std::unique_ptr<grpc::Server>> server = env::StartEnvServer(
      HostPort(address, static_cast<int>(port)), options, &service, &bound_port);
  if (!server.ok()) return Fail(server.status());
  std::printf("viper env serve: listening on %s (auth: %s, max sessions: %d)\n",
              HostPort(address, bound_port).c_str(), options.auth_token.empty() ? "none" : "token",
              options.max_sessions);
  std::fflush(stdout);
  if (!p.GetString("port-file").empty()) {
    std::ofstream(p.GetString("port-file")) << bound_port << "\n";
  }

  int signal_number = 0;
  sigwait(&stop_signals, &signal_number);
  std::printf("viper env serve: %s received, shutting down\n",
              signal_number == SIGINT ? "SIGINT" : "SIGTERM");
  std::fflush(stdout);
  // In-flight calls get a few seconds to finish; new ones are refused at once.
  (*server)->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(10));
  (*server)->Wait();
  return 0;
}

}  // namespace viper::cli
