#include "common/metrics/metrics_http_server.h"

#include <dlfcn.h>
#include <pthread.h>

#include <civetweb.h>

#include <cstring>
#include <mutex>
#include <utility>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "common/metrics/metrics.h"

// Debian's civetweb creates its worker threads with a fixed 100 KiB stack (compile-time
// USE_STACK_SIZE). glibc carves every loaded library's static TLS out of each thread's stack, and
// a process with libtorch loads more than that (OpenBLAS 60 KiB + glog 30 KiB + libtorch 10 KiB),
// so pthread_create fails ("Cannot create threads: error 0"). Raising requests below a floor
// keeps civetweb (and anything else asking for tiny stacks) working; larger requests pass through.
extern "C" int pthread_attr_setstacksize(pthread_attr_t* attr, size_t size) {
  using Fn = int (*)(pthread_attr_t*, size_t);
  static const Fn real = reinterpret_cast<Fn>(dlsym(RTLD_NEXT, "pthread_attr_setstacksize"));
  constexpr size_t kFloor = size_t{1} << 20;
  return real(attr, size < kFloor ? kFloor : size);
}

namespace viper {
namespace {

constexpr char kMetricsContentType[] = "text/plain; version=0.0.4; charset=utf-8";
constexpr char kTextContentType[] = "text/plain; charset=utf-8";

}  // namespace

// civetweb reports the useful reason (e.g. "cannot bind to ...: Address
// already in use") only via log_message, while mg_start2's error text is
// generic. This collects messages per context; it is the context's user_data
// and must outlive the context.
class MetricsHttpServer::StartupLog {
 public:
  void Append(absl::string_view message) {
    absl::MutexLock lock(&mu_);
    if (!capturing_) return;
    if (!text_.empty()) text_.append("; ");
    text_.append(message.data(), message.size());
  }
  // Later messages (runtime I/O errors) are not interesting to Start().
  std::string StopAndTake() {
    absl::MutexLock lock(&mu_);
    capturing_ = false;
    return std::move(text_);
  }

 private:
  absl::Mutex mu_;
  bool capturing_ ABSL_GUARDED_BY(mu_) = true;
  std::string text_ ABSL_GUARDED_BY(mu_);
};

namespace {

int OnLogMessage(const mg_connection* conn, const char* message) {
  if (conn != nullptr && message != nullptr) {
    auto* log = static_cast<MetricsHttpServer::StartupLog*>(mg_get_user_data(mg_get_context(conn)));
    if (log != nullptr) log->Append(message);
  }
  return 1;  // Handled: no error_log_file is configured anyway.
}

// Accepts "[host:]port" with a decimal port; anything civetweb-specific
// (lists, "s"/"r" suffixes for TLS/redirect) is rejected so port() is
// unambiguous.
absl::Status ValidateListenAddress(absl::string_view address) {
  if (address.empty()) return absl::InvalidArgumentError("metrics listen address is empty");
  for (char c : address) {
    if (c == ',' || absl::ascii_isspace(static_cast<unsigned char>(c))) {
      return absl::InvalidArgumentError(
          absl::StrCat("metrics listen address \"", address, "\" must be a single host:port"));
    }
  }
  const size_t colon = address.rfind(':');
  const absl::string_view port =
      colon == absl::string_view::npos ? address : address.substr(colon + 1);
  int value = -1;
  bool digits = !port.empty();
  for (char c : port) digits = digits && absl::ascii_isdigit(static_cast<unsigned char>(c));
  if (!digits || !absl::SimpleAtoi(port, &value) || value < 0 || value > 65535) {
    return absl::InvalidArgumentError(
        absl::StrCat("metrics listen address \"", address, "\" needs a port in [0, 65535]"));
  }
  if (colon == 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("metrics listen address \"", address, "\" has an empty host"));
  }
  return absl::OkStatus();
}

void SendResponse(mg_connection* conn, int status, const char* content_type, absl::string_view body,
                  bool head_only) {
  mg_response_header_start(conn, status);
  mg_response_header_add(conn, "Content-Type", content_type, -1);
  const std::string length = absl::StrCat(body.size());
  mg_response_header_add(conn, "Content-Length", length.c_str(), -1);
  // Scrapes must never be served stale by an intermediate cache.
  mg_response_header_add(conn, "Cache-Control", "no-store", -1);
  if (status == 405) mg_response_header_add(conn, "Allow", "GET, HEAD", -1);
  mg_response_header_send(conn);
  if (!head_only && !body.empty()) mg_write(conn, body.data(), body.size());
}

}  // namespace

MetricsHttpServer::MetricsHttpServer(const MetricsRegistry* registry, std::string listen_address)
    : registry_(registry), listen_address_(std::move(listen_address)) {}

absl::StatusOr<std::unique_ptr<MetricsHttpServer>> MetricsHttpServer::Start(
    const MetricsRegistry* registry, std::string listen_address) {
  if (registry == nullptr) return absl::InvalidArgumentError("metrics registry is null");
  if (absl::Status s = ValidateListenAddress(listen_address); !s.ok()) return s;

  // mg_init_library is not thread-safe on first use; do it once and never
  // undo it, since other code in the process may use civetweb too.
  static std::once_flag init_once;
  std::call_once(init_once, [] { mg_init_library(0); });

  // Owned by the server from here on: the context keeps pointing at it.
  auto log = std::make_unique<StartupLog>();

  std::unique_ptr<MetricsHttpServer> server(
      new MetricsHttpServer(registry, std::move(listen_address)));

  mg_callbacks callbacks;
  std::memset(&callbacks, 0, sizeof(callbacks));
  callbacks.log_message = &OnLogMessage;
  // clang-format off
  const char* options[] = {
      "listening_ports", server->listen_address_.c_str(),
      "num_threads", "4",
      "request_timeout_ms", "10000",
      "enable_keep_alive", "no",
      nullptr,
  };
  // clang-format on
  mg_init_data init;
  std::memset(&init, 0, sizeof(init));
  init.callbacks = &callbacks;
  init.user_data = log.get();
  init.configuration_options = options;
  char error_text[256] = "";
  unsigned error_code = 0;
  mg_error_data error;
  std::memset(&error, 0, sizeof(error));
  error.code = &error_code;
  error.text = error_text;
  error.text_buffer_size = sizeof(error_text);

  server->ctx_ = mg_start2(&init, &error);
  std::string details = log->StopAndTake();
  if (server->ctx_ == nullptr) {
    if (details.empty()) details = error_text[0] != '\0' ? error_text : "unknown error";
    return absl::UnavailableError(absl::StrCat("cannot start metrics HTTP server on ",
                                               server->listen_address_, ": ", details));
  }
  server->startup_log_ = std::move(log);

  mg_server_port ports[4];
  std::memset(ports, 0, sizeof(ports));
  const int n = mg_get_server_ports(server->ctx_, 4, ports);
  if (n < 1 || ports[0].port <= 0) {
    // The destructor stops the context.
    return absl::InternalError(absl::StrCat("metrics HTTP server on ", server->listen_address_,
                                            " started but reports no bound port"));
  }
  server->port_ = ports[0].port;

  // One catch-all handler so unknown paths (and sub-paths like /metrics/x)
  // get the same plain 404 instead of civetweb's file-serving logic. A request
  // racing with this call gets civetweb's own 404: without document_root it
  // never serves files.
  mg_set_request_handler(server->ctx_, "/", &MetricsHttpServer::HandleRequest, server.get());
  return server;
}

MetricsHttpServer::~MetricsHttpServer() {
  // mg_stop joins all worker threads, so no handler touches *this afterwards.
  if (ctx_ != nullptr) mg_stop(ctx_);
}

int MetricsHttpServer::HandleRequest(mg_connection* conn, void* cbdata) {
  const auto* self = static_cast<const MetricsHttpServer*>(cbdata);
  const mg_request_info* info = mg_get_request_info(conn);
  const absl::string_view method = info->request_method ? info->request_method : "";
  const absl::string_view path = info->local_uri ? info->local_uri : "";
  const bool head = method == "HEAD";
  const bool known = path == "/metrics" || path == "/healthz";

  if (!known) {
    SendResponse(conn, 404, kTextContentType, "not found\n", head);
    return 404;
  }
  if (method != "GET" && !head) {
    SendResponse(conn, 405, kTextContentType, "method not allowed\n", false);
    return 405;
  }
  if (path == "/healthz") {
    SendResponse(conn, 200, kTextContentType, "ok", head);
  } else {
    SendResponse(conn, 200, kMetricsContentType, self->registry_->Expose(), head);
  }
  return 200;
}

}  // namespace viper
