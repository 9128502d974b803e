// Minimal Prometheus client: counters, gauges and histograms grouped into
// labelled families, rendered in text exposition format 0.0.4.
//
// Usage:
//   auto* steps = DefaultRegistry()
//                     .AddCounter("viper_actor_steps_total", "Env steps.", {"env"})
//                     .value();
//   Counter* pong = steps->WithLabels({"pong"});  // cache this pointer
//   pong->Increment();                              // lock-free
//
// Ownership and lifetime: families and children are owned by the registry and
// never deleted before it, so the returned pointers stay valid for the
// registry's lifetime (forever for DefaultRegistry()).
//
// Error handling:
//   * Invalid metric/label names, bad bucket bounds and conflicting
//     re-registration are returned as non-OK statuses from Add*().
//   * Calling WithLabels() with the wrong number of values is a programming
//     error. It never crashes: it returns a per-family "detached" child that
//     accepts updates but is never exposed. Use TryWithLabels() to get an
//     InvalidArgumentError instead.
#pragma once

#include <atomic>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/hash/hash.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "absl/types/span.h"

namespace viper {

class MetricsRegistry;
template <typename T>
class Family;

// Monotonic counter. Increment() is a lock-free CAS loop, safe from any thread.
class Counter {
 public:
  Counter(const Counter&) = delete;
  Counter& operator=(const Counter&) = delete;

  // Negative and NaN deltas are ignored: counters must never go down, and a
  // silent drop is safer on hot paths than crashing the process.
  void Increment(double delta = 1.0);
  double Value() const { return value_.load(std::memory_order_relaxed); }

 private:
  friend class Family<Counter>;
  Counter() = default;

  std::atomic<double> value_{0.0};
};

// Value that can go up and down. All operations are lock-free.
class Gauge {
 public:
  Gauge(const Gauge&) = delete;
  Gauge& operator=(const Gauge&) = delete;

  void Set(double value) { value_.store(value, std::memory_order_relaxed); }
  void Add(double delta);
  void Sub(double delta) { Add(-delta); }
  double Value() const { return value_.load(std::memory_order_relaxed); }

 private:
  friend class Family<Gauge>;
  Gauge() = default;

  std::atomic<double> value_{0.0};
};

// Histogram with fixed upper bounds. Observe() is lock-free: it bumps one
// per-bucket atomic count and CAS-adds to the sum.
class Histogram {
 public:
  Histogram(const Histogram&) = delete;
  Histogram& operator=(const Histogram&) = delete;

  // A value equal to a bound is counted in that bound's bucket (le = "<=").
  // NaN lands only in the implicit +Inf bucket.
  void Observe(double value);

  // Snapshot accessors (not atomic across buckets; fine for tests/exposition).
  // Returns cumulative counts, one per bound plus a final +Inf entry.
  std::vector<uint64_t> CumulativeCounts() const;
  uint64_t Count() const;
  double Sum() const { return sum_.load(std::memory_order_relaxed); }
  // Finite upper bounds, strictly increasing (no trailing +Inf).
  const std::vector<double>& bounds() const { return *bounds_; }

 private:
  friend class Family<Histogram>;
  explicit Histogram(std::shared_ptr<const std::vector<double>> bounds);

  std::shared_ptr<const std::vector<double>> bounds_;
  // Non-cumulative; size bounds_->size() + 1, the last is the +Inf bucket.
  std::unique_ptr<std::atomic<uint64_t>[]> counts_;
  std::atomic<double> sum_{0.0};
};

// Common bucket layouts. Both return an empty vector on invalid input, which
// AddHistogram() then treats as "only +Inf".
std::vector<double> DefaultHistogramBuckets();  // .005 .. 10 (seconds)
std::vector<double> ExponentialBuckets(double start, double factor, int count);
std::vector<double> LinearBuckets(double start, double width, int count);

namespace metrics_internal {

enum class MetricType { kCounter, kGauge, kHistogram };

// Hash/equality over label-value tuples that accept both the stored
// std::vector<std::string> and a caller's Span<const string_view>, so a
// WithLabels() lookup hit does not allocate.
struct LabelValuesHash {
  using is_transparent = void;
  size_t operator()(const std::vector<std::string>& v) const;
  size_t operator()(absl::Span<const absl::string_view> v) const;
};
struct LabelValuesEq {
  using is_transparent = void;
  bool operator()(const std::vector<std::string>& a, const std::vector<std::string>& b) const {
    return a == b;
  }
  bool operator()(const std::vector<std::string>& a, absl::Span<const absl::string_view> b) const;
  bool operator()(absl::Span<const absl::string_view> a, const std::vector<std::string>& b) const {
    return (*this)(b, a);
  }
};

// Type-erased family so the registry can hold and render all kinds.
class FamilyBase {
 public:
  virtual ~FamilyBase() = default;
  FamilyBase(const FamilyBase&) = delete;
  FamilyBase& operator=(const FamilyBase&) = delete;

  const std::string& name() const { return name_; }
  const std::string& help() const { return help_; }
  const std::vector<std::string>& label_names() const { return label_names_; }
  MetricType type() const { return type_; }

  // Appends HELP/TYPE and all samples; appends nothing if there are no
  // children yet (a labelled family nobody has used).
  virtual void AppendTo(std::string* out) const = 0;

 protected:
  FamilyBase(MetricType type, std::string name, std::string help,
             std::vector<std::string> label_names)
      : type_(type),
        name_(std::move(name)),
        help_(std::move(help)),
        label_names_(std::move(label_names)) {}

 private:
  const MetricType type_;
  const std::string name_;
  const std::string help_;
  const std::vector<std::string> label_names_;
};

}  // namespace metrics_internal

// A named metric with a fixed set of label names; one child per distinct
// tuple of label values.
template <typename T>
class Family final : public metrics_internal::FamilyBase {
 public:
  // Returns the child for `label_values` (one per label name, in order),
  // creating it on first use. After the first call this is a reader-locked
  // hash lookup without allocation; hot paths should still cache the pointer.
  // Wrong arity returns the detached child (see file comment). Never null.
  T* WithLabels(absl::Span<const absl::string_view> label_values);

  // Same, but reports wrong arity as InvalidArgumentError.
  absl::StatusOr<T*> TryWithLabels(absl::Span<const absl::string_view> label_values);

  // Shorthand for a family without labels (on a labelled family this is the
  // detached child, like any wrong-arity call).
  T* Get() { return WithLabels({}); }

  void AppendTo(std::string* out) const override;

  // Only for histograms; empty otherwise.
  const std::vector<double>& bounds() const { return *bounds_; }

 private:
  friend class MetricsRegistry;
  Family(metrics_internal::MetricType type, std::string name, std::string help,
         std::vector<std::string> label_names, std::shared_ptr<const std::vector<double>> bounds);

  std::unique_ptr<T> NewChild() const;

  const std::shared_ptr<const std::vector<double>> bounds_;
  // Receives updates made with a wrong label count; never rendered.
  const std::unique_ptr<T> detached_;

  mutable absl::Mutex mu_;
  absl::flat_hash_map<std::vector<std::string>, std::unique_ptr<T>,
                      metrics_internal::LabelValuesHash, metrics_internal::LabelValuesEq>
      children_ ABSL_GUARDED_BY(mu_);
};

using CounterFamily = Family<Counter>;
using GaugeFamily = Family<Gauge>;
using HistogramFamily = Family<Histogram>;

extern template class Family<Counter>;
extern template class Family<Gauge>;
extern template class Family<Histogram>;

// Thread-safe set of families. Registration is meant for startup; updates to
// children and Expose() may run concurrently from any thread.
class MetricsRegistry {
 public:
  MetricsRegistry() = default;
  MetricsRegistry(const MetricsRegistry&) = delete;
  MetricsRegistry& operator=(const MetricsRegistry&) = delete;

  // Registers a family. Errors:
  //   InvalidArgument: name not [a-zA-Z_:][a-zA-Z0-9_:]*, a label name not
  //     [a-zA-Z_][a-zA-Z0-9_]*, a label starting with "__", duplicate label
  //     names, "le" on a histogram, or bucket bounds that are NaN / not
  //     strictly increasing.
  //   AlreadyExists: the name (or a histogram's _bucket/_sum/_count series)
  //     is taken by a family with a different type/help/labels/buckets.
  // Re-registering an identical family returns the existing one, so several
  // modules may declare the same metric on DefaultRegistry().
  // Families without labels get their single child created immediately, so
  // they are exposed (as 0) before the first update.
  absl::StatusOr<CounterFamily*> AddCounter(absl::string_view name, absl::string_view help,
                                            std::vector<std::string> label_names = {});
  absl::StatusOr<GaugeFamily*> AddGauge(absl::string_view name, absl::string_view help,
                                        std::vector<std::string> label_names = {});
  // `bucket_bounds` are finite upper bounds; a trailing +Inf is accepted and
  // dropped since the +Inf bucket is always emitted.
  absl::StatusOr<HistogramFamily*> AddHistogram(absl::string_view name, absl::string_view help,
                                                std::vector<double> bucket_bounds,
                                                std::vector<std::string> label_names = {});

  // Renders every family in text format 0.0.4. Families are sorted by name
  // and children by label values, so output is deterministic.
  std::string Expose() const;

 private:
  // Shared by the Add*() functions; defined and instantiated in metrics.cc.
  template <typename T>
  absl::StatusOr<Family<T>*> Register(metrics_internal::MetricType type, absl::string_view name,
                                      absl::string_view help, std::vector<std::string> label_names,
                                      std::vector<double> bounds);

  mutable absl::Mutex mu_;
  // std::map keeps families ordered by name for Expose().
  std::map<std::string, std::unique_ptr<metrics_internal::FamilyBase>, std::less<>> families_
      ABSL_GUARDED_BY(mu_);
};

// Process-wide registry; never destroyed, so cached pointers stay valid
// during static destruction.
MetricsRegistry& DefaultRegistry();

// Exposed for tests and for other exporters.
bool IsValidMetricName(absl::string_view name);
bool IsValidLabelName(absl::string_view name);
// Prometheus number spelling: "3", "0.1", "+Inf", "-Inf", "NaN".
std::string FormatMetricValue(double value);
std::string EscapeLabelValue(absl::string_view value);
std::string EscapeHelp(absl::string_view help);

}  // namespace viper
