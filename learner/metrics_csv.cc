#include "learner/metrics_csv.h"

#include <algorithm>
#include <filesystem>
#include <system_error>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/file_io.h"
#include "common/status_macros.h"

namespace viper::learner {
namespace fs = std::filesystem;

namespace {

size_t Columns(const std::string& line) { return std::count(line.begin(), line.end(), ',') + 1; }

// Streams the old table (its header already read from `in`) under the new header, each row
// padded to the new width; a table of any length, never held in memory whole.
absl::Status Widen(const std::string& path, std::ifstream& in, const std::string& header) {
  const size_t width = Columns(header);
  AtomicFileWriter out(path);
  VIPER_RETURN_IF_ERROR(out.Open());
  std::string row = header;
  do {
    if (row.empty()) continue;
    if (const size_t have = Columns(row); have < width) row.append(width - have, ',');
    row.push_back('\n');
    VIPER_RETURN_IF_ERROR(out.Write(row.data(), row.size()));
  } while (std::getline(in, row));
  return out.Commit();
}

}  // namespace

absl::StatusOr<std::ofstream> OpenMetricsCsv(const std::string& path, const std::string& header,
                                             std::string* note) {
  if (note) note->clear();
  std::error_code ec;
  const auto size = fs::file_size(path, ec);  // an error: no file yet
  if (!ec && size > 0) {
    std::ifstream in(path);
    std::string old_header;
    if (!std::getline(in, old_header)) {
      return absl::InternalError(absl::StrCat("cannot read the header of ", path));
    }
    if (old_header == header) {
      // The usual resume: nothing to change.
    } else if (absl::StartsWith(header, absl::StrCat(old_header, ","))) {
      VIPER_RETURN_IF_ERROR(Widen(path, in, header));
      if (note) {
        *note = absl::StrCat(path, ": header had ", Columns(old_header), " columns, now ",
                             Columns(header), "; earlier rows padded with empty cells");
      }
    } else {
      std::string kept;
      for (int n = 1;; ++n) {
        kept = absl::StrCat(path, ".", n, ".old");
        if (!fs::exists(kept, ec)) break;
      }
      fs::rename(path, kept, ec);
      if (ec) {
        return absl::InternalError(
            absl::StrCat("cannot move ", path, " aside to ", kept, ": ", ec.message()));
      }
      if (note) {
        *note = absl::StrCat(path, ": unknown header \"", old_header, "\"; kept as ", kept,
                             ", new table started");
      }
    }
  }
  std::ofstream csv(path, std::ios::app);
  if (!csv) return absl::InternalError(absl::StrCat("cannot open ", path, " for appending"));
  if (fs::file_size(path, ec) == 0) csv << header << "\n" << std::flush;
  return csv;
}

}  // namespace viper::learner
