// Serves a MetricsRegistry over HTTP for Prometheus scrapes (civetweb):
//   GET /metrics  -> text format 0.0.4
//   GET /healthz  -> "ok"
//   anything else -> 404 (non-GET/HEAD methods on the two paths -> 405)
#pragma once

#include <memory>
#include <string>

#include "absl/status/statusor.h"

struct mg_connection;
struct mg_context;

namespace viper {

class MetricsRegistry;

class MetricsHttpServer {
 public:
  // Starts listening on `listen_address` ("host:port", e.g. "127.0.0.1:0" or
  // "0.0.0.0:9100"; port 0 picks a free port, see port()). `registry` is not
  // owned and must outlive the server. Errors: InvalidArgument for a
  // malformed address, Unavailable (message names the address) when civetweb
  // cannot start, e.g. because the port is already in use.
  static absl::StatusOr<std::unique_ptr<MetricsHttpServer>> Start(const MetricsRegistry* registry,
                                                                  std::string listen_address);

  MetricsHttpServer(const MetricsHttpServer&) = delete;
  MetricsHttpServer& operator=(const MetricsHttpServer&) = delete;

  // Stops accepting and waits for in-flight requests to finish. Takes up to
  // ~2 s: civetweb's accept loop only checks for shutdown between polls.
  ~MetricsHttpServer();

  // The port actually bound (resolved when 0 was requested).
  int port() const { return port_; }
  const std::string& listen_address() const { return listen_address_; }

  // Collects civetweb log lines during startup; public only so the C
  // callback in the .cc file can name it.
  class StartupLog;

 private:
  MetricsHttpServer(const MetricsRegistry* registry, std::string listen_address);

  static int HandleRequest(mg_connection* conn, void* cbdata);

  const MetricsRegistry* const registry_;
  const std::string listen_address_;
  // The context's user_data; members outlive the mg_stop() in ~MetricsHttpServer.
  std::unique_ptr<StartupLog> startup_log_;
  mg_context* ctx_ = nullptr;
  int port_ = 0;
};

}  // namespace viper
