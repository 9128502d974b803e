#include "learner/checkpoint.h"

#include <signal.h>
#include <unistd.h>

#include <cerrno>

#include <algorithm>
#include <set>
#include <filesystem>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "common/file_io.h"
#include "common/status_macros.h"

namespace viper::learner {

namespace fs = std::filesystem;

namespace {

constexpr char kPrefix[] = "ckpt-";

absl::Status FsyncPath(const fs::path& p, bool directory) {
  bool open_failed = false;
  if (SyncPath(p.string(), directory, &open_failed) == 0) return absl::OkStatus();
  if (open_failed) return absl::InternalError(absl::StrCat("cannot open ", p.string(), " to fsync"));
  return absl::InternalError(absl::StrCat("fsync failed on ", p.string()));
}

std::vector<fs::path> CompleteCheckpoints(const std::string& root) {
  std::vector<fs::path> out;
  std::error_code ec;
  if (!fs::is_directory(root, ec)) return out;
  for (const auto& e : fs::directory_iterator(root, ec)) {
    const std::string name = e.path().filename().string();
    if (name.rfind(kPrefix, 0) == 0 && fs::exists(e.path() / "state.json")) out.push_back(e.path());
  }
  std::sort(out.begin(), out.end());
  return out;
}

void Diff(const nlohmann::json& a, const nlohmann::json& b, const std::string& prefix, std::vector<std::string>* out) {
  if (a.is_object() && b.is_object()) {
    std::set<std::string> keys;
    for (auto it = a.begin(); it != a.end(); ++it) keys.insert(it.key());
    for (auto it = b.begin(); it != b.end(); ++it) keys.insert(it.key());
    for (const auto& k : keys) {
      const std::string name = prefix.empty() ? k : prefix + "." + k;
      if (!a.contains(k)) out->push_back(absl::StrCat(name, ": absent in the checkpoint, ", b[k].dump(), " now"));
      else if (!b.contains(k)) out->push_back(absl::StrCat(name, ": ", a[k].dump(), " in the checkpoint, absent now"));
      else Diff(a[k], b[k], name, out);
    }
    return;
  }
  if (a != b) out->push_back(absl::StrCat(prefix, ": ", a.dump(), " in the checkpoint, ", b.dump(), " now"));
}

}  // namespace

std::vector<std::string> ConfigDifferences(const nlohmann::json& stored, const nlohmann::json& current) {
  std::vector<std::string> out;
  Diff(stored, current, "", &out);
  return out;
}

absl::Status WriteCheckpoint(const std::string& root, const LearnerState& state, const agent::Policy& policy,
                             torch::optim::Optimizer& optimizer, const nlohmann::json& config, int keep_last) {
  std::error_code ec;
  fs::create_directories(root, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot create ", root, ": ", ec.message()));
  const std::string name = absl::StrFormat("%s%08d", kPrefix, state.updates);
  const fs::path final_dir = fs::path(root) / name;
  const fs::path tmp = fs::path(root) / absl::StrCat(".tmp-", name, "-", ::getpid());
  fs::remove_all(tmp, ec);
  fs::create_directories(tmp, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot create ", tmp.string(), ": ", ec.message()));
  // A write that fails (a full disk) leaves no half-written folder behind.
  struct RemoveUnlessRenamed {
    fs::path dir;
    ~RemoveUnlessRenamed() {
      std::error_code ignored;
      if (!dir.empty()) fs::remove_all(dir, ignored);
    }
  } cleanup{tmp};

  VIPER_RETURN_IF_ERROR(policy.SaveAdapter(tmp.string()));
  {
    torch::serialize::OutputArchive archive;
    optimizer.save(archive);
    try {
      archive.save_to((tmp / "optimizer.pt").string());
    } catch (const std::exception& e) {
      return absl::InternalError(absl::StrCat("cannot write optimizer state: ", e.what()));
    }
  }
  nlohmann::json j = {{"format", "viper-learner-checkpoint/1"},
                      {"policy_version", state.policy_version},
                      {"updates", state.updates},
                      {"wal_consumed_offset", state.wal_consumed_offset},
                      {"rng_counter", state.rng_counter},
                      {"counters", state.counters}};
  VIPER_RETURN_IF_ERROR(WriteFileAtomically((tmp / "run_config.json").string(), config.dump(1)));
  // state.json last: its presence marks a complete checkpoint.
  VIPER_RETURN_IF_ERROR(WriteFileAtomically((tmp / "state.json").string(), j.dump(1)));
  for (const auto& e : fs::directory_iterator(tmp)) VIPER_RETURN_IF_ERROR(FsyncPath(e.path(), false));
  VIPER_RETURN_IF_ERROR(FsyncPath(tmp, true));
  fs::remove_all(final_dir, ec);  // a same-numbered leftover from before a crash
  fs::rename(tmp, final_dir, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot rename ", tmp.string(), ": ", ec.message()));
  cleanup.dir.clear();
  VIPER_RETURN_IF_ERROR(FsyncPath(root, true));

  auto all = CompleteCheckpoints(root);
  for (size_t i = 0; keep_last > 0 && i + keep_last < all.size(); ++i) fs::remove_all(all[i], ec);
  return absl::OkStatus();
}

std::vector<std::string> RemoveAbandonedCheckpoints(const std::string& root) {
  std::vector<std::string> removed;
  std::error_code ec;
  if (!fs::is_directory(root, ec)) return removed;
  for (const auto& e : fs::directory_iterator(root, ec)) {
    const std::string name = e.path().filename().string();
    if (name.rfind(absl::StrCat(".tmp-", kPrefix), 0) != 0) continue;
    const size_t dash = name.rfind('-');
    int pid = 0;
    if (!absl::SimpleAtoi(name.substr(dash + 1), &pid) || pid <= 0) continue;
    if (::kill(pid, 0) == 0 || errno != ESRCH) continue;  // its writer still runs
    fs::remove_all(e.path(), ec);
    removed.push_back(name);
  }
  return removed;
}

std::optional<std::string> LatestCheckpoint(const std::string& root) {
  auto all = CompleteCheckpoints(root);
  if (all.empty()) return std::nullopt;
  return all.back().string();
}

absl::StatusOr<LearnerState> ReadCheckpoint(const std::string& dir, agent::Policy* policy,
                                            torch::optim::Optimizer* optimizer, const nlohmann::json& config) {
  const fs::path d(dir);
  VIPER_ASSIGN_OR_RETURN(std::string config_text, ReadTextFile((d / "run_config.json").string()));
  nlohmann::json stored = nlohmann::json::parse(config_text, nullptr, false);
  if (stored.is_discarded()) return absl::DataLossError(absl::StrCat(dir, "/run_config.json is not valid JSON"));
  if (auto diffs = ConfigDifferences(stored, config); !diffs.empty()) {
    return absl::FailedPreconditionError(absl::StrCat("the config does not match checkpoint ", dir,
                                                      " (start a new run or restore the config): ",
                                                      absl::StrJoin(diffs, "; ")));
  }
  VIPER_ASSIGN_OR_RETURN(std::string state_text, ReadTextFile((d / "state.json").string()));
  nlohmann::json j = nlohmann::json::parse(state_text, nullptr, false);
  if (j.is_discarded() || j.value("format", "") != "viper-learner-checkpoint/1") {
    return absl::DataLossError(absl::StrCat(dir, "/state.json is not a learner checkpoint state"));
  }
  VIPER_RETURN_IF_ERROR(policy->LoadAdapter(dir));
  if (optimizer != nullptr) {
    try {
      torch::serialize::InputArchive archive;
      archive.load_from((d / "optimizer.pt").string());
      optimizer->load(archive);
    } catch (const std::exception& e) {
      return absl::DataLossError(absl::StrCat(dir, "/optimizer.pt: ", e.what()));
    }
  }
  LearnerState s;
  s.policy_version = j.value("policy_version", int64_t{0});
  s.updates = j.value("updates", int64_t{0});
  s.wal_consumed_offset = j.value("wal_consumed_offset", uint64_t{0});
  s.rng_counter = j.value("rng_counter", uint64_t{0});
  s.counters = j.value("counters", nlohmann::json::object());
  return s;
}

}  // namespace viper::learner
