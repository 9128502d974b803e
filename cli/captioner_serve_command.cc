// viper captioner serve: the captioning service as a process.
#include <malloc.h>
#include <signal.h>

#include <fstream>
#include <iostream>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/strip.h"
#include "captioner_service/caption_server.h"
#include "captioner_service/florence/florence_captioner.h"
#include "cli/commands.h"
#include "models/core/device.h"

namespace viper::cli {

int CaptionerServe(const Args& args) {
  ArgParser p("captioner serve", "Serves a captioner over gRPC (CaptionerService): dynamic batching, deadlines, "
                                 "bounded queue, LRU cache by image content, /metrics, graceful shutdown on "
                                 "SIGINT/SIGTERM.");
  p.AddString("model", "runs/captioner", "captioner model folder");
  p.AddString("address", "127.0.0.1", "listen host (0.0.0.0 for other machines)");
  p.AddInt("port", 50061, "listen port (0 = any free)");
  p.AddString("metrics-address", "127.0.0.1:9461", "host:port for /metrics ('' = none)");
  p.AddString("auth-token-file", "", "file holding the shared bearer token");
  p.AddString("device", "cpu", "cpu, cuda or cuda:N (the model runs there)");
  AddCaptionServerFlags(p);
  AddTlsFlags(p, /*client=*/false);
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  auto options = CaptionServerOptionsFromFlags(p);
  if (!options.ok()) return Fail(options.status());
  options->address = absl::StrCat(p.GetString("address"), ":", p.GetInt("port"));
  options->metrics_address = p.GetString("metrics-address");
  absl::StatusOr<TlsOptions> tls = TlsOptionsFromFlags(p, /*client=*/false);
  if (!tls.ok()) return Fail(tls.status());
  options->tls = *std::move(tls);
  if (!p.GetString("auth-token-file").empty()) {
    std::ifstream in(p.GetString("auth-token-file"));
    std::string token;
    if (!in || !std::getline(in, token) || absl::StripAsciiWhitespace(token).empty()) {
      return Fail(absl::InvalidArgumentError(absl::StrCat("cannot read a token from ", p.GetString("auth-token-file"))));
    }
    options->auth_token = std::string(absl::StripAsciiWhitespace(token));
  }
  // Hundreds of gRPC threads handling ~1 MiB requests make glibc grow one malloc arena per
  // thread and hold on to freed memory; two arenas keep resident memory flat under load
  // (measured: 424 -> 554 MiB over 60 s with the default, 358-382 MiB with 2).
  mallopt(M_ARENA_MAX, 2);
  auto device = models::ParseAvailableDevice(p.GetString("device"));
  if (!device.ok()) return Fail(device.status());
  auto cap = captioner_service::FlorenceCaptioner::Load(p.GetString("model"), *device);
  if (!cap.ok()) return Fail(cap.status());
  sigset_t stop;
  sigemptyset(&stop);
  sigaddset(&stop, SIGINT);
  sigaddset(&stop, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &stop, nullptr);  // before gRPC threads exist, so only sigwait sees them
  auto server = captioner_service::StartCaptionServer(*options, std::shared_ptr<captioner_service::Captioner>(std::move(*cap)));
  if (!server.ok()) return Fail(server.status());
  std::cout << absl::StrFormat("captioner listening on %s:%d (metrics port %d)", p.GetString("address"),
                               (*server)->port(), (*server)->metrics_port())
            << std::endl;
  int sig = 0;
  sigwait(&stop, &sig);
  std::cout << "captioner: shutting down (in-flight requests finish)" << std::endl;
  (*server)->Shutdown();
  return 0;
}

}  // namespace viper::cli
