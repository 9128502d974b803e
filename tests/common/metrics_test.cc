#include "common/metrics/metrics.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <map>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "common/metrics/metrics_http_server.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace viper {
namespace {

using ::testing::HasSubstr;
using ::testing::Not;
using ::testing::NotNull;

constexpr double kInf = std::numeric_limits<double>::infinity();

// ---------------------------------------------------------------------------
// Exposition.

TEST(MetricsExposeTest, ExactTextForCounterGaugeAndHistogram) {
  MetricsRegistry registry;
  // Registered out of order on purpose: output must be sorted by name.
  auto requests =
      registry.AddCounter("viper_requests_total", "Requests handled.", {"method", "code"});
  ASSERT_TRUE(requests.ok()) << requests.status();
  auto depth = registry.AddGauge("viper_queue_depth", "Items queued.");
  ASSERT_TRUE(depth.ok()) << depth.status();
  auto latency = registry.AddHistogram("viper_latency_seconds", "Latency.", {0.125, 0.5, 1});
  ASSERT_TRUE(latency.ok()) << latency.status();

  (*requests)->WithLabels({"POST", "500"})->Increment();
  (*requests)->WithLabels({"GET", "404"})->Increment(0.5);
  (*requests)->WithLabels({"GET", "200"})->Increment(3);
  (*depth)->Get()->Set(7);
  (*depth)->Get()->Add(-2.5);
  // Binary-exact values so the sum has one exact spelling; 0.125 sits on a
  // bound and must count in that bucket.
  for (double v : {0.0625, 0.125, 0.25, 0.75, 2.0}) (*latency)->Get()->Observe(v);

  EXPECT_EQ(registry.Expose(),
            "# HELP viper_latency_seconds Latency.\n"
            "# TYPE viper_latency_seconds histogram\n"
            "viper_latency_seconds_bucket{le=\"0.125\"} 2\n"
            "viper_latency_seconds_bucket{le=\"0.5\"} 3\n"
            "viper_latency_seconds_bucket{le=\"1\"} 4\n"
            "viper_latency_seconds_bucket{le=\"+Inf\"} 5\n"
            "viper_latency_seconds_sum 3.1875\n"
            "viper_latency_seconds_count 5\n"
            "# HELP viper_queue_depth Items queued.\n"
            "# TYPE viper_queue_depth gauge\n"
            "viper_queue_depth 4.5\n"
            "# HELP viper_requests_total Requests handled.\n"
            "# TYPE viper_requests_total counter\n"
            "viper_requests_total{method=\"GET\",code=\"200\"} 3\n"
            "viper_requests_total{method=\"GET\",code=\"404\"} 0.5\n"
            "viper_requests_total{method=\"POST\",code=\"500\"} 1\n");
}

TEST(MetricsExposeTest, LabelledHistogramPutsLeLastAndSumCountPerChild) {
  MetricsRegistry registry;
  auto h = registry.AddHistogram("step_seconds", "Step time.", {1, 2, kInf}, {"stage"});
  ASSERT_TRUE(h.ok()) << h.status();
  EXPECT_EQ((*h)->bounds(), std::vector<double>({1, 2}));  // Trailing +Inf dropped.
  (*h)->WithLabels({"b"})->Observe(5);
  (*h)->WithLabels({"a"})->Observe(1.5);
  (*h)->WithLabels({"a"})->Observe(-3);

  EXPECT_EQ(registry.Expose(),
            "# HELP step_seconds Step time.\n"
            "# TYPE step_seconds histogram\n"
            "step_seconds_bucket{stage=\"a\",le=\"1\"} 1\n"
            "step_seconds_bucket{stage=\"a\",le=\"2\"} 2\n"
            "step_seconds_bucket{stage=\"a\",le=\"+Inf\"} 2\n"
            "step_seconds_sum{stage=\"a\"} -1.5\n"
            "step_seconds_count{stage=\"a\"} 2\n"
            "step_seconds_bucket{stage=\"b\",le=\"1\"} 0\n"
            "step_seconds_bucket{stage=\"b\",le=\"2\"} 0\n"
            "step_seconds_bucket{stage=\"b\",le=\"+Inf\"} 1\n"
            "step_seconds_sum{stage=\"b\"} 5\n"
            "step_seconds_count{stage=\"b\"} 1\n");
}

TEST(MetricsExposeTest, EscapesLabelValuesAndHelp) {
  MetricsRegistry registry;
  auto c = registry.AddCounter("esc_total", "Path C:\\tmp\nsecond \"line\"", {"v"});
  ASSERT_TRUE(c.ok()) << c.status();
  (*c)->WithLabels({"a\\b\"c\nd"})->Increment(2);

  EXPECT_EQ(registry.Expose(),
            "# HELP esc_total Path C:\\\\tmp\\nsecond \"line\"\n"
            "# TYPE esc_total counter\n"
            "esc_total{v=\"a\\\\b\\\"c\\nd\"} 2\n");
  EXPECT_EQ(EscapeLabelValue("x\\\"\n"), "x\\\\\\\"\\n");
  EXPECT_EQ(EscapeHelp("x\\\"\n"), "x\\\\\"\\n");
}

TEST(MetricsExposeTest, UnlabelledFamiliesStartAtZeroAndUnusedLabelledAreOmitted) {
  MetricsRegistry registry;
  ASSERT_TRUE(registry.AddCounter("a_total", "A.").ok());
  ASSERT_TRUE(registry.AddCounter("b_total", "B.", {"x"}).ok());
  ASSERT_TRUE(registry.AddHistogram("c", "", {1}).ok());
  EXPECT_EQ(registry.Expose(),
            "# HELP a_total A.\n"
            "# TYPE a_total counter\n"
            "a_total 0\n"
            "# TYPE c histogram\n"
            "c_bucket{le=\"1\"} 0\n"
            "c_bucket{le=\"+Inf\"} 0\n"
            "c_sum 0\n"
            "c_count 0\n");
}

TEST(MetricsExposeTest, GaugeSpecialValues) {
  MetricsRegistry registry;
  auto g = registry.AddGauge("g", "G.", {"k"});
  ASSERT_TRUE(g.ok());
  (*g)->WithLabels({"a"})->Set(kInf);
  (*g)->WithLabels({"b"})->Set(-kInf);
  (*g)->WithLabels({"c"})->Set(std::nan(""));
  (*g)->WithLabels({"d"})->Set(0.1);
  EXPECT_EQ(registry.Expose(),
            "# HELP g G.\n"
            "# TYPE g gauge\n"
            "g{k=\"a\"} +Inf\n"
            "g{k=\"b\"} -Inf\n"
            "g{k=\"c\"} NaN\n"
            "g{k=\"d\"} 0.1\n");
}

TEST(MetricsFormatTest, NumberSpelling) {
  EXPECT_EQ(FormatMetricValue(3), "3");
  EXPECT_EQ(FormatMetricValue(-2), "-2");
  EXPECT_EQ(FormatMetricValue(0), "0");
  EXPECT_EQ(FormatMetricValue(-0.0), "0");
  EXPECT_EQ(FormatMetricValue(1234567890123.0), "1234567890123");
  EXPECT_EQ(FormatMetricValue(9007199254740992.0), "9007199254740992");
  EXPECT_EQ(FormatMetricValue(0.1), "0.1");
  EXPECT_EQ(FormatMetricValue(2.5), "2.5");
  EXPECT_EQ(FormatMetricValue(1e20), "1e+20");
  EXPECT_EQ(FormatMetricValue(kInf), "+Inf");
  EXPECT_EQ(FormatMetricValue(-kInf), "-Inf");
  EXPECT_EQ(FormatMetricValue(std::nan("")), "NaN");
  for (double v : {1.0 / 3, 2.0 / 3 * 1e-9, 123456.789e50, 5e-324, 0.1 + 0.2}) {
    const std::string s = FormatMetricValue(v);
    EXPECT_THAT(s, Not(HasSubstr(" ")));
    EXPECT_EQ(std::strtod(s.c_str(), nullptr), v) << s;
  }
}

// ---------------------------------------------------------------------------
// Validation.

TEST(MetricsRegistryTest, RejectsInvalidMetricNames) {
  MetricsRegistry registry;
  for (const char* bad : {"", "1abc", "a-b", "a b", "a.b", "caf\xc3\xa9", "x{y}"}) {
    auto c = registry.AddCounter(bad, "h");
    EXPECT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument) << "name: " << bad;
    EXPECT_EQ(registry.AddGauge(bad, "h").status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_EQ(registry.AddHistogram(bad, "h", {1}).status().code(),
              absl::StatusCode::kInvalidArgument);
  }
  for (const char* good : {"a", "_x", ":x", "ns:sub_name_total", "A9"}) {
    EXPECT_TRUE(registry.AddCounter(good, "h").ok()) << good;
  }
  EXPECT_TRUE(IsValidMetricName("a:b"));
  EXPECT_FALSE(IsValidLabelName("a:b"));
  EXPECT_EQ(registry.Expose().find("# TYPE  "), std::string::npos);
}

TEST(MetricsRegistryTest, RejectsInvalidLabelNames) {
  MetricsRegistry registry;
  for (const char* bad : {"", "1a", "a:b", "a-b", "__reserved"}) {
    EXPECT_EQ(registry.AddCounter("m_total", "h", {"ok", bad}).status().code(),
              absl::StatusCode::kInvalidArgument)
        << "label: " << bad;
  }
  EXPECT_EQ(registry.AddGauge("m", "h", {"dup", "dup"}).status().code(),
            absl::StatusCode::kInvalidArgument);
  auto le = registry.AddHistogram("h", "h", {1}, {"le"});
  EXPECT_EQ(le.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(le.status().message(), HasSubstr("le"));
  // "le" is only reserved for histograms.
  EXPECT_TRUE(registry.AddGauge("g", "h", {"le", "_private"}).ok());
}

TEST(MetricsRegistryTest, RejectsBadBuckets) {
  MetricsRegistry registry;
  EXPECT_EQ(registry.AddHistogram("h1", "h", {1, 1}).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(registry.AddHistogram("h2", "h", {2, 1}).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(registry.AddHistogram("h3", "h", {std::nan("")}).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(registry.AddHistogram("h4", "h", {-kInf, 1}).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(registry.AddHistogram("h5", "h", {1, kInf, 2}).status().code(),
            absl::StatusCode::kInvalidArgument);
  auto only_inf = registry.AddHistogram("h6", "h", {});
  ASSERT_TRUE(only_inf.ok());
  (*only_inf)->Get()->Observe(42);
  EXPECT_THAT(registry.Expose(), HasSubstr("h6_bucket{le=\"+Inf\"} 1\nh6_sum 42\nh6_count 1\n"));
}

TEST(MetricsRegistryTest, IdenticalReRegistrationReturnsSameFamilyConflictsFail) {
  MetricsRegistry registry;
  auto a = registry.AddCounter("jobs_total", "Jobs.", {"kind"});
  auto b = registry.AddCounter("jobs_total", "Jobs.", {"kind"});
  ASSERT_TRUE(a.ok());
  ASSERT_TRUE(b.ok());
  EXPECT_EQ(*a, *b);
  EXPECT_EQ(registry.AddGauge("jobs_total", "Jobs.", {"kind"}).status().code(),
            absl::StatusCode::kAlreadyExists);
  EXPECT_EQ(registry.AddCounter("jobs_total", "Jobs.", {"other"}).status().code(),
            absl::StatusCode::kAlreadyExists);
  EXPECT_EQ(registry.AddCounter("jobs_total", "Other help.", {"kind"}).status().code(),
            absl::StatusCode::kAlreadyExists);

  auto h = registry.AddHistogram("lat", "L.", {1, 2});
  ASSERT_TRUE(h.ok());
  EXPECT_EQ(*registry.AddHistogram("lat", "L.", {1, 2, kInf}), *h);
  EXPECT_EQ(registry.AddHistogram("lat", "L.", {1, 3}).status().code(),
            absl::StatusCode::kAlreadyExists);
  // Series names emitted by a histogram are taken, in both directions.
  EXPECT_EQ(registry.AddCounter("lat_count", "x").status().code(),
            absl::StatusCode::kAlreadyExists);
  EXPECT_EQ(registry.AddGauge("lat_bucket", "x").status().code(), absl::StatusCode::kAlreadyExists);
  ASSERT_TRUE(registry.AddGauge("q_sum", "x").ok());
  EXPECT_EQ(registry.AddHistogram("q", "x", {1}).status().code(), absl::StatusCode::kAlreadyExists);
}

TEST(MetricsFamilyTest, WrongLabelCountGoesToDetachedChild) {
  MetricsRegistry registry;
  auto fam = registry.AddCounter("lbl_total", "L.", {"a", "b"});
  ASSERT_TRUE(fam.ok());
  Counter* wrong = (*fam)->WithLabels({"only_one"});
  ASSERT_THAT(wrong, NotNull());
  wrong->Increment(5);
  EXPECT_EQ((*fam)->WithLabels({"1", "2", "3"}), wrong);
  EXPECT_EQ((*fam)->Get(), wrong);
  EXPECT_EQ(registry.Expose(), "");  // Nothing valid was recorded.

  auto status = (*fam)->TryWithLabels({"x"});
  EXPECT_EQ(status.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(status.status().message(), HasSubstr("lbl_total"));
  auto ok = (*fam)->TryWithLabels({"x", "y"});
  ASSERT_TRUE(ok.ok());
  EXPECT_NE(*ok, wrong);
  EXPECT_EQ(*ok, (*fam)->WithLabels({"x", "y"}));
}

TEST(MetricsFamilyTest, ChildPointersAreStableAcrossGrowth) {
  MetricsRegistry registry;
  auto fam = registry.AddGauge("stable", "S.", {"a", "b"});
  ASSERT_TRUE(fam.ok());
  Gauge* first = (*fam)->WithLabels({"a", "b"});
  first->Set(11);
  // Force many rehashes.
  for (int i = 0; i < 2000; ++i) {
    const std::string v = absl::StrCat(i);
    (*fam)->WithLabels({v, v})->Set(i);
  }
  EXPECT_EQ((*fam)->WithLabels({"a", "b"}), first);
  EXPECT_EQ(first->Value(), 11);
  // Label values "a","b" vs "ab","" must be different children.
  EXPECT_NE((*fam)->WithLabels({"ab", ""}), first);
  const std::string text = registry.Expose();
  EXPECT_THAT(text, HasSubstr("stable{a=\"a\",b=\"b\"} 11\n"));
  EXPECT_THAT(text, HasSubstr("stable{a=\"1999\",b=\"1999\"} 1999\n"));
}

TEST(MetricsFamilyTest, CounterIgnoresNegativeAndNaN) {
  MetricsRegistry registry;
  Counter* c = (*registry.AddCounter("mono_total", "M."))->Get();
  c->Increment(2);
  c->Increment(-1);
  c->Increment(std::nan(""));
  c->Increment();
  EXPECT_EQ(c->Value(), 3);
}

TEST(MetricsFamilyTest, HistogramNaNGoesToInfBucketOnly) {
  MetricsRegistry registry;
  Histogram* h = (*registry.AddHistogram("nan_h", "N.", {1}))->Get();
  h->Observe(std::nan(""));
  EXPECT_EQ(h->CumulativeCounts(), std::vector<uint64_t>({0, 1}));
  EXPECT_EQ(h->Count(), 1u);
}

TEST(MetricsBucketsTest, Helpers) {
  EXPECT_EQ(ExponentialBuckets(1, 2, 4), std::vector<double>({1, 2, 4, 8}));
  EXPECT_EQ(LinearBuckets(0, 0.5, 3), std::vector<double>({0, 0.5, 1}));
  EXPECT_TRUE(ExponentialBuckets(0, 2, 4).empty());
  EXPECT_TRUE(LinearBuckets(1, -1, 4).empty());
  EXPECT_EQ(DefaultHistogramBuckets().size(), 11u);
  MetricsRegistry registry;
  EXPECT_TRUE(registry.AddHistogram("d", "D.", DefaultHistogramBuckets()).ok());
}

TEST(MetricsConcurrencyTest, EightThreadsSumExactly) {
  MetricsRegistry registry;
  auto counters = registry.AddCounter("conc_total", "C.", {"k"});
  auto gauges = registry.AddGauge("conc_gauge", "G.");
  auto hists = registry.AddHistogram("conc_hist", "H.", {0.5, 1.5});
  ASSERT_TRUE(counters.ok() && gauges.ok() && hists.ok());
  constexpr int kThreads = 8;
  constexpr int kIters = 100000;

  std::atomic<bool> done{false};
  // Scrapes race with updates; they must not crash or deadlock.
  std::thread scraper([&] {
    while (!done.load()) EXPECT_FALSE(registry.Expose().empty());
  });
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      // First-use creation of "shared" races across all threads.
      Counter* shared = (*counters)->WithLabels({"shared"});
      Counter* own = (*counters)->WithLabels({absl::StrCat("t", t)});
      Gauge* g = (*gauges)->Get();
      Histogram* h = (*hists)->Get();
      for (int i = 0; i < kIters; ++i) {
        shared->Increment();
        own->Increment(2);
        g->Add(1);
        h->Observe(1);
        if (i % 1000 == 0) {
          EXPECT_EQ((*counters)->WithLabels({"shared"}), shared);
        }
      }
    });
  }
  for (auto& th : threads) th.join();
  done.store(true);
  scraper.join();

  EXPECT_EQ((*counters)->WithLabels({"shared"})->Value(), double{kThreads} * kIters);
  for (int t = 0; t < kThreads; ++t) {
    EXPECT_EQ((*counters)->WithLabels({absl::StrCat("t", t)})->Value(), 2.0 * kIters);
  }
  EXPECT_EQ((*gauges)->Get()->Value(), double{kThreads} * kIters);
  Histogram* h = (*hists)->Get();
  EXPECT_EQ(h->Count(), uint64_t{kThreads} * kIters);
  EXPECT_EQ(h->Sum(), double{kThreads} * kIters);
  EXPECT_EQ(h->CumulativeCounts(),
            std::vector<uint64_t>({0, uint64_t{kThreads} * kIters, uint64_t{kThreads} * kIters}));
  EXPECT_THAT(registry.Expose(), HasSubstr("conc_total{k=\"shared\"} 800000\n"));
}

TEST(MetricsRegistryTest, DefaultRegistryIsASingleton) {
  EXPECT_EQ(&DefaultRegistry(), &DefaultRegistry());
  auto a = DefaultRegistry().AddCounter("metrics_test_default_total", "D.");
  auto b = DefaultRegistry().AddCounter("metrics_test_default_total", "D.");
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(*a, *b);
}

// ---------------------------------------------------------------------------
// HTTP.

struct HttpResponse {
  std::string status_line;
  int status = 0;
  std::map<std::string, std::string> headers;  // Names lower-cased.
  std::string body;
};

// Minimal HTTP/1.1 client over a POSIX socket; "Connection: close" lets us
// read the response until EOF.
absl::StatusOr<HttpResponse> HttpRequest(int port, const std::string& method,
                                         const std::string& path) {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return absl::InternalError(absl::StrCat("socket: ", strerror(errno)));
  timeval tv{5, 0};
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
  setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof(tv));
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<uint16_t>(port));
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0) {
    const int err = errno;
    close(fd);
    return absl::UnavailableError(absl::StrCat("connect: ", strerror(err)));
  }
  const std::string request = absl::StrCat(method, " ", path,
                                           " HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                                           "Connection: close\r\n\r\n");
  size_t sent = 0;
  while (sent < request.size()) {
    const ssize_t n = send(fd, request.data() + sent, request.size() - sent, MSG_NOSIGNAL);
    if (n <= 0) {
      close(fd);
      return absl::InternalError("send failed");
    }
    sent += static_cast<size_t>(n);
  }
  std::string raw;
  char buf[4096];
  while (true) {
    const ssize_t n = recv(fd, buf, sizeof(buf), 0);
    if (n == 0) break;
    if (n < 0) {
      close(fd);
      return absl::DeadlineExceededError(absl::StrCat("recv: ", strerror(errno)));
    }
    raw.append(buf, static_cast<size_t>(n));
  }
  close(fd);

  const size_t header_end = raw.find("\r\n\r\n");
  if (header_end == std::string::npos) {
    return absl::DataLossError(absl::StrCat("no header terminator in: ", raw));
  }
  HttpResponse resp;
  std::vector<std::string> lines = absl::StrSplit(raw.substr(0, header_end), "\r\n");
  resp.status_line = lines[0];
  std::vector<std::string> parts = absl::StrSplit(lines[0], absl::MaxSplits(' ', 2));
  if (parts.size() < 2 || !absl::SimpleAtoi(parts[1], &resp.status)) {
    return absl::DataLossError(absl::StrCat("bad status line: ", lines[0]));
  }
  for (size_t i = 1; i < lines.size(); ++i) {
    const size_t colon = lines[i].find(':');
    if (colon == std::string::npos) continue;
    resp.headers[absl::AsciiStrToLower(lines[i].substr(0, colon))] =
        std::string(absl::StripAsciiWhitespace(lines[i].substr(colon + 1)));
  }
  resp.body = raw.substr(header_end + 4);
  return resp;
}

class MetricsHttpServerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    auto c = registry_.AddCounter("http_test_total", "Test counter.", {"path"});
    ASSERT_TRUE(c.ok());
    counter_ = (*c)->WithLabels({"/x"});
    counter_->Increment(41);
    auto server = MetricsHttpServer::Start(&registry_, "127.0.0.1:0");
    ASSERT_TRUE(server.ok()) << server.status();
    server_ = std::move(*server);
    ASSERT_GT(server_->port(), 0);
  }

  MetricsRegistry registry_;
  Counter* counter_ = nullptr;
  std::unique_ptr<MetricsHttpServer> server_;
};

TEST_F(MetricsHttpServerTest, ServesMetricsWithPrometheusContentType) {
  auto resp = HttpRequest(server_->port(), "GET", "/metrics");
  ASSERT_TRUE(resp.ok()) << resp.status();
  EXPECT_EQ(resp->status_line, "HTTP/1.1 200 OK");
  EXPECT_EQ(resp->headers["content-type"], "text/plain; version=0.0.4; charset=utf-8");
  EXPECT_EQ(resp->headers["content-length"], absl::StrCat(resp->body.size()));
  EXPECT_EQ(resp->body,
            "# HELP http_test_total Test counter.\n"
            "# TYPE http_test_total counter\n"
            "http_test_total{path=\"/x\"} 41\n");

  // Each scrape reflects current values.
  counter_->Increment();
  resp = HttpRequest(server_->port(), "GET", "/metrics?x=1");
  ASSERT_TRUE(resp.ok()) << resp.status();
  EXPECT_THAT(resp->body, HasSubstr("http_test_total{path=\"/x\"} 42\n"));
}

TEST_F(MetricsHttpServerTest, HealthzReturnsOk) {
  auto resp = HttpRequest(server_->port(), "GET", "/healthz");
  ASSERT_TRUE(resp.ok()) << resp.status();
  EXPECT_EQ(resp->status, 200);
  EXPECT_EQ(resp->body, "ok");
}

TEST_F(MetricsHttpServerTest, UnknownPathsAre404) {
  for (const char* path : {"/", "/nope", "/metrics/extra", "/metricsx", "/healthz/"}) {
    auto resp = HttpRequest(server_->port(), "GET", path);
    ASSERT_TRUE(resp.ok()) << resp.status();
    EXPECT_EQ(resp->status, 404) << path;
    EXPECT_THAT(resp->body, Not(HasSubstr("http_test_total"))) << path;
  }
}

TEST_F(MetricsHttpServerTest, HeadHasNoBodyAndPostIs405) {
  auto head = HttpRequest(server_->port(), "HEAD", "/metrics");
  ASSERT_TRUE(head.ok()) << head.status();
  EXPECT_EQ(head->status, 200);
  EXPECT_EQ(head->body, "");
  auto post = HttpRequest(server_->port(), "POST", "/metrics");
  ASSERT_TRUE(post.ok()) << post.status();
  EXPECT_EQ(post->status, 405);
  EXPECT_EQ(post->headers["allow"], "GET, HEAD");
}

TEST_F(MetricsHttpServerTest, SecondServerOnSamePortFailsNamingTheAddress) {
  const std::string address = absl::StrCat("127.0.0.1:", server_->port());
  auto second = MetricsHttpServer::Start(&registry_, address);
  ASSERT_FALSE(second.ok());
  EXPECT_EQ(second.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(second.status().message(), HasSubstr(address));
  EXPECT_THAT(second.status().message(), HasSubstr("in use"));
  // The first server is unaffected.
  auto resp = HttpRequest(server_->port(), "GET", "/healthz");
  ASSERT_TRUE(resp.ok()) << resp.status();
  EXPECT_EQ(resp->body, "ok");
}

TEST_F(MetricsHttpServerTest, DestructorStopsListening) {
  const int port = server_->port();
  server_.reset();
  auto resp = HttpRequest(port, "GET", "/healthz");
  EXPECT_FALSE(resp.ok());
}

TEST(MetricsHttpServerStartTest, RejectsMalformedAddresses) {
  MetricsRegistry registry;
  for (const char* bad : {"", "127.0.0.1:", "127.0.0.1:http", "127.0.0.1:70000",
                          "127.0.0.1:80,127.0.0.1:81", ":80", "127.0.0.1:443s"}) {
    auto s = MetricsHttpServer::Start(&registry, bad);
    EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument) << bad;
  }
  EXPECT_EQ(MetricsHttpServer::Start(nullptr, "127.0.0.1:0").status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(MetricsHttpServerStartTest, UnbindableHostFailsNamingTheAddress) {
  MetricsRegistry registry;
  // TEST-NET-1 is never a local address, so bind fails with EADDRNOTAVAIL.
  auto s = MetricsHttpServer::Start(&registry, "192.0.2.1:0");
  ASSERT_FALSE(s.ok());
  EXPECT_EQ(s.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(s.status().message(), HasSubstr("192.0.2.1:0"));
}

}  // namespace
}  // namespace viper
