#include "absl/strings/string_view.h"
#include "common/metrics/metrics.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <limits>
#include <type_traits>
#include <utility>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_replace.h"

namespace viper {
namespace {

using metrics_internal::FamilyBase;
using metrics_internal::MetricType;

// Relaxed ordering is enough: each metric is an independent value and
// scrapes only need eventual visibility.
void AtomicAdd(std::atomic<double>& target, double delta) {
  double current = target.load(std::memory_order_relaxed);
  while (!target.compare_exchange_weak(current, current + delta, std::memory_order_relaxed)) {
  }
}

static_assert(std::atomic<double>::is_always_lock_free, "hot paths assume lock-free doubles");
static_assert(std::atomic<uint64_t>::is_always_lock_free, "hot paths assume lock-free counts");

absl::string_view TypeName(MetricType type) {
  switch (type) {
    case MetricType::kCounter:
      return "counter";
    case MetricType::kGauge:
      return "gauge";
    case MetricType::kHistogram:
      return "histogram";
  }
  return "untyped";
}

constexpr absl::string_view kHistogramSuffixes[] = {"_bucket", "_sum", "_count"};

template <typename It>
size_t HashLabelValues(It begin, It end) {
  // Both overloads must agree, so hash each element as a string_view.
  size_t h = absl::Hash<size_t>()(static_cast<size_t>(end - begin));
  for (It it = begin; it != end; ++it) {
    h = absl::Hash<std::pair<size_t, absl::string_view>>()({h, absl::string_view(*it)});
  }
  return h;
}

// Renders `name="value",...` (no braces) for a child's label values.
std::string RenderLabelPairs(const std::vector<std::string>& names,
                             const std::vector<std::string>& values) {
  std::string out;
  for (size_t i = 0; i < names.size(); ++i) {
    if (i > 0) out.push_back(',');
    absl::StrAppend(&out, names[i], "=\"", EscapeLabelValue(values[i]), "\"");
  }
  return out;
}

// `pairs` is the pre-rendered label list, possibly empty.
void AppendSample(std::string* out, absl::string_view name, absl::string_view suffix,
                  absl::string_view pairs, double value) {
  absl::StrAppend(out, name, suffix);
  if (!pairs.empty()) absl::StrAppend(out, "{", pairs, "}");
  absl::StrAppend(out, " ", FormatMetricValue(value), "\n");
}

void AppendChild(std::string* out, const FamilyBase& family, const std::string& pairs,
                 const Counter& c) {
  AppendSample(out, family.name(), "", pairs, c.Value());
}

void AppendChild(std::string* out, const FamilyBase& family, const std::string& pairs,
                 const Gauge& g) {
  AppendSample(out, family.name(), "", pairs, g.Value());
}

void AppendChild(std::string* out, const FamilyBase& family, const std::string& pairs,
                 const Histogram& h) {
  // Take one snapshot so _count always equals the +Inf bucket.
  const std::vector<uint64_t> cumulative = h.CumulativeCounts();
  const std::vector<double>& bounds = h.bounds();
  const std::string prefix = pairs.empty() ? "" : absl::StrCat(pairs, ",");
  for (size_t i = 0; i < cumulative.size(); ++i) {
    const double le = i < bounds.size() ? bounds[i] : std::numeric_limits<double>::infinity();
    const std::string bucket_pairs = absl::StrCat(prefix, "le=\"", FormatMetricValue(le), "\"");
    AppendSample(out, family.name(), "_bucket", bucket_pairs, static_cast<double>(cumulative[i]));
  }
  AppendSample(out, family.name(), "_sum", pairs, h.Sum());
  AppendSample(out, family.name(), "_count", pairs, static_cast<double>(cumulative.back()));
}

absl::Status ValidateLabelNames(MetricType type, absl::string_view metric,
                                const std::vector<std::string>& label_names) {
  for (size_t i = 0; i < label_names.size(); ++i) {
    const std::string& label = label_names[i];
    if (!IsValidLabelName(label)) {
      return absl::InvalidArgumentError(
          absl::StrCat("metric ", metric, ": invalid label name \"", label, "\""));
    }
    if (absl::StartsWith(label, "__")) {
      return absl::InvalidArgumentError(
          absl::StrCat("metric ", metric, ": label name \"", label, "\" is reserved (\"__\")"));
    }
    if (type == MetricType::kHistogram && label == "le") {
      return absl::InvalidArgumentError(
          absl::StrCat("histogram ", metric, ": label name \"le\" is reserved"));
    }
    for (size_t j = 0; j < i; ++j) {
      if (label_names[j] == label) {
        return absl::InvalidArgumentError(
            absl::StrCat("metric ", metric, ": duplicate label name \"", label, "\""));
      }
    }
  }
  return absl::OkStatus();
}

// Drops an optional trailing +Inf (always emitted anyway) and checks order.
absl::Status NormalizeBounds(absl::string_view metric, std::vector<double>* bounds) {
  if (!bounds->empty() && bounds->back() == std::numeric_limits<double>::infinity()) {
    bounds->pop_back();
  }
  for (size_t i = 0; i < bounds->size(); ++i) {
    const double b = (*bounds)[i];
    if (!std::isfinite(b)) {
      return absl::InvalidArgumentError(absl::StrCat("histogram ", metric, ": bucket bound ",
                                                     FormatMetricValue(b), " is not finite"));
    }
    if (i > 0 && !((*bounds)[i - 1] < b)) {
      return absl::InvalidArgumentError(
          absl::StrCat("histogram ", metric, ": bucket bounds must be strictly increasing, got ",
                       FormatMetricValue((*bounds)[i - 1]), " then ", FormatMetricValue(b)));
    }
  }
  return absl::OkStatus();
}

}  // namespace

// ---------------------------------------------------------------------------
// Children.

void Counter::Increment(double delta) {
  if (!(delta >= 0)) return;  // Also rejects NaN.
  AtomicAdd(value_, delta);
}

void Gauge::Add(double delta) { AtomicAdd(value_, delta); }

Histogram::Histogram(std::shared_ptr<const std::vector<double>> bounds)
    : bounds_(std::move(bounds)),
      counts_(std::make_unique<std::atomic<uint64_t>[]>(bounds_->size() + 1)) {
  for (size_t i = 0; i <= bounds_->size(); ++i) counts_[i].store(0, std::memory_order_relaxed);
}

void Histogram::Observe(double value) {
  const std::vector<double>& b = *bounds_;
  // lower_bound finds the first bound >= value, matching le semantics. NaN
  // compares false against everything, so route it to +Inf explicitly.
  const size_t index =
      std::isnan(value) ? b.size() : std::lower_bound(b.begin(), b.end(), value) - b.begin();
  counts_[index].fetch_add(1, std::memory_order_relaxed);
  AtomicAdd(sum_, value);
}

std::vector<uint64_t> Histogram::CumulativeCounts() const {
  std::vector<uint64_t> out(bounds_->size() + 1);
  uint64_t running = 0;
  for (size_t i = 0; i < out.size(); ++i) {
    running += counts_[i].load(std::memory_order_relaxed);
    out[i] = running;
  }
  return out;
}

uint64_t Histogram::Count() const { return CumulativeCounts().back(); }

std::vector<double> DefaultHistogramBuckets() {
  return {0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10};
}

std::vector<double> ExponentialBuckets(double start, double factor, int count) {
  std::vector<double> out;
  if (!(start > 0) || !(factor > 1) || count < 1) return out;
  out.reserve(count);
  double b = start;
  for (int i = 0; i < count; ++i, b *= factor) out.push_back(b);
  return out;
}

std::vector<double> LinearBuckets(double start, double width, int count) {
  std::vector<double> out;
  if (!std::isfinite(start) || !(width > 0) || count < 1) return out;
  out.reserve(count);
  // Multiply rather than accumulate so bounds do not drift.
  for (int i = 0; i < count; ++i) out.push_back(start + width * i);
  return out;
}

// ---------------------------------------------------------------------------
// Label-value hashing.

namespace metrics_internal {

size_t LabelValuesHash::operator()(const std::vector<std::string>& v) const {
  return HashLabelValues(v.begin(), v.end());
}

size_t LabelValuesHash::operator()(absl::Span<const absl::string_view> v) const {
  return HashLabelValues(v.begin(), v.end());
}

bool LabelValuesEq::operator()(const std::vector<std::string>& a,
                               absl::Span<const absl::string_view> b) const {
  if (a.size() != b.size()) return false;
  for (size_t i = 0; i < a.size(); ++i) {
    if (a[i] != b[i]) return false;
  }
  return true;
}

}  // namespace metrics_internal

// ---------------------------------------------------------------------------
// Families.

template <typename T>
std::unique_ptr<T> Family<T>::NewChild() const {
  // Child constructors are private (friend Family<T>) so children can only be
  // created here and therefore always belong to a family.
  if constexpr (std::is_same_v<T, Histogram>) {
    return std::unique_ptr<T>(new T(bounds_));
  } else {
    return std::unique_ptr<T>(new T());
  }
}

template <typename T>
Family<T>::Family(MetricType type, std::string name, std::string help,
                  std::vector<std::string> label_names,
                  std::shared_ptr<const std::vector<double>> bounds)
    : FamilyBase(type, std::move(name), std::move(help), std::move(label_names)),
      bounds_(std::move(bounds)),
      detached_(NewChild()) {}

template <typename T>
T* Family<T>::WithLabels(absl::Span<const absl::string_view> label_values) {
  if (label_values.size() != label_names().size()) return detached_.get();
  {
    absl::ReaderMutexLock lock(&mu_);
    auto it = children_.find(label_values);
    if (it != children_.end()) return it->second.get();
  }
  std::vector<std::string> key;
  key.reserve(label_values.size());
  for (absl::string_view v : label_values) key.emplace_back(v);
  absl::MutexLock lock(&mu_);
  // Another thread may have inserted it between the two locks.
  auto [it, inserted] = children_.try_emplace(std::move(key));
  if (inserted) it->second = NewChild();
  return it->second.get();
}

template <typename T>
absl::StatusOr<T*> Family<T>::TryWithLabels(absl::Span<const absl::string_view> label_values) {
  if (label_values.size() != label_names().size()) {
    return absl::InvalidArgumentError(absl::StrCat("metric ", name(), " has ", label_names().size(),
                                                   " label(s) [", absl::StrJoin(label_names(), ","),
                                                   "], got ", label_values.size(), " value(s)"));
  }
  return WithLabels(label_values);
}

template <typename T>
void Family<T>::AppendTo(std::string* out) const {
  // Render under the lock: map slots (and their keys) move on rehash, and
  // holding a reader lock only delays first-time WithLabels() calls.
  absl::ReaderMutexLock lock(&mu_);
  if (children_.empty()) return;
  using Entry = typename decltype(children_)::value_type;
  std::vector<const Entry*> sorted;
  sorted.reserve(children_.size());
  for (const Entry& e : children_) sorted.push_back(&e);
  std::sort(sorted.begin(), sorted.end(),
            [](const Entry* a, const Entry* b) { return a->first < b->first; });

  if (!help().empty()) absl::StrAppend(out, "# HELP ", name(), " ", EscapeHelp(help()), "\n");
  absl::StrAppend(out, "# TYPE ", name(), " ", TypeName(type()), "\n");
  for (const Entry* e : sorted) {
    AppendChild(out, *this, RenderLabelPairs(label_names(), e->first), *e->second);
  }
}

template class Family<Counter>;
template class Family<Gauge>;
template class Family<Histogram>;

// ---------------------------------------------------------------------------
// Registry.

template <typename T>
absl::StatusOr<Family<T>*> MetricsRegistry::Register(MetricType type, absl::string_view name,
                                                     absl::string_view help,
                                                     std::vector<std::string> label_names,
                                                     std::vector<double> bounds) {
  if (!IsValidMetricName(name)) {
    return absl::InvalidArgumentError(absl::StrCat("invalid metric name \"", name, "\""));
  }
  if (absl::Status s = ValidateLabelNames(type, name, label_names); !s.ok()) return s;
  if (type == MetricType::kHistogram) {
    if (absl::Status s = NormalizeBounds(name, &bounds); !s.ok()) return s;
  }

  absl::MutexLock lock(&mu_);
  if (auto it = families_.find(name); it != families_.end()) {
    FamilyBase* existing = it->second.get();
    bool same = existing->type() == type && existing->help() == help &&
                existing->label_names() == label_names;
    if (same && type == MetricType::kHistogram) {
      same = static_cast<Family<Histogram>*>(existing)->bounds() == bounds;
    }
    if (!same) {
      return absl::AlreadyExistsError(
          absl::StrCat("metric ", name,
                       " is already registered with a different type, help, labels or buckets"));
    }
    return static_cast<Family<T>*>(existing);
  }

  // A histogram also owns name_bucket/_sum/_count; those must not clash with
  // other families in either direction.
  for (absl::string_view suffix : kHistogramSuffixes) {
    if (type == MetricType::kHistogram && families_.count(absl::StrCat(name, suffix)) > 0) {
      return absl::AlreadyExistsError(absl::StrCat("histogram ", name, " would emit ", name, suffix,
                                                   ", which is already registered"));
    }
    if (absl::EndsWith(name, suffix)) {
      auto it = families_.find(name.substr(0, name.size() - suffix.size()));
      if (it != families_.end() && it->second->type() == MetricType::kHistogram) {
        return absl::AlreadyExistsError(absl::StrCat(
            "metric ", name, " clashes with a series of histogram ", it->second->name()));
      }
    }
  }

  const bool unlabelled = label_names.empty();
  auto family = std::unique_ptr<Family<T>>(
      new Family<T>(type, std::string(name), std::string(help), std::move(label_names),
                    std::make_shared<const std::vector<double>>(std::move(bounds))));
  // Unlabelled metrics are exposed as 0 from the start, like other clients.
  if (unlabelled) family->Get();
  Family<T>* raw = family.get();
  families_.emplace(std::string(name), std::move(family));
  return raw;
}

absl::StatusOr<CounterFamily*> MetricsRegistry::AddCounter(absl::string_view name,
                                                           absl::string_view help,
                                                           std::vector<std::string> label_names) {
  return Register<Counter>(MetricType::kCounter, name, help, std::move(label_names), {});
}

absl::StatusOr<GaugeFamily*> MetricsRegistry::AddGauge(absl::string_view name,
                                                       absl::string_view help,
                                                       std::vector<std::string> label_names) {
  return Register<Gauge>(MetricType::kGauge, name, help, std::move(label_names), {});
}

absl::StatusOr<HistogramFamily*> MetricsRegistry::AddHistogram(
    absl::string_view name, absl::string_view help, std::vector<double> bucket_bounds,
    std::vector<std::string> label_names) {
  return Register<Histogram>(MetricType::kHistogram, name, help, std::move(label_names),
                             std::move(bucket_bounds));
}

std::string MetricsRegistry::Expose() const {
  std::string out;
  absl::ReaderMutexLock lock(&mu_);
  for (const auto& [name, family] : families_) family->AppendTo(&out);
  return out;
}

MetricsRegistry& DefaultRegistry() {
  // Leaked on purpose: metrics may be touched during static destruction.
  static MetricsRegistry* const registry = new MetricsRegistry();
  return *registry;
}

// ---------------------------------------------------------------------------
// Text-format helpers.

namespace {

bool IsAlpha(char c) { return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z'); }
bool IsDigit(char c) { return c >= '0' && c <= '9'; }

}  // namespace

bool IsValidMetricName(absl::string_view name) {
  if (name.empty()) return false;
  if (!(IsAlpha(name[0]) || name[0] == '_' || name[0] == ':')) return false;
  for (char c : name.substr(1)) {
    if (!(IsAlpha(c) || IsDigit(c) || c == '_' || c == ':')) return false;
  }
  return true;
}

bool IsValidLabelName(absl::string_view name) {
  if (name.empty()) return false;
  if (!(IsAlpha(name[0]) || name[0] == '_')) return false;
  for (char c : name.substr(1)) {
    if (!(IsAlpha(c) || IsDigit(c) || c == '_')) return false;
  }
  return true;
}

std::string FormatMetricValue(double value) {
  if (std::isnan(value)) return "NaN";
  if (std::isinf(value)) return value > 0 ? "+Inf" : "-Inf";
  // Integral values up to 2^53 are exact; print them plainly ("3", not "3e+00").
  constexpr double kMaxExactInteger = 9007199254740992.0;
  if (value == std::floor(value) && std::fabs(value) <= kMaxExactInteger) {
    return absl::StrCat(static_cast<int64_t>(value));
  }
  // Shortest representation that parses back to the same double.
  char buf[64];
  const std::to_chars_result r = std::to_chars(buf, buf + sizeof(buf), value);
  return std::string(buf, r.ptr);
}

std::string EscapeLabelValue(absl::string_view value) {
  return absl::StrReplaceAll(value, {{"\\", "\\\\"}, {"\"", "\\\""}, {"\n", "\\n"}});
}

std::string EscapeHelp(absl::string_view help) {
  return absl::StrReplaceAll(help, {{"\\", "\\\\"}, {"\n", "\\n"}});
}

}  // namespace viper
