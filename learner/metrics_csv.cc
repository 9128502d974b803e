#include "learner/metrics_csv.h"

#include <algorithm>
#include <filesystem>
#include <system_error>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "common/file_io.h"

namespace viper::learner {
namespace fs = std::filesystem;

namespace {

size_t Columns(const std::string& line) { return std::count(line.begin(), line.end(), ',') + 1; }

// The old table under the new header, each row padded to the new width.
absl::Status Widen(const std::string& path, const std::string& text, const std::string& header) {
  const size_t width = Columns(header);
  std::string out = absl::StrCat(header, "\n");
  bool first = true;
  for (absl::string_view row : absl::StrSplit(text, '\n', absl::SkipEmpty())) {
    if (first) {
      first = false;
      continue;
    }  // the old header
    std::string r(row);
    const size_t have = Columns(r);
    if (have < width) r.append(width - have, ',');
    absl::StrAppend(&out, r, "\n");
  }
  return WriteFileAtomically(path, out);
}

}  // namespace

absl::StatusOr<std::ofstream> OpenMetricsCsv(const std::string& path, const std::string& header,
                                             std::string* note) {
  if (note) note->clear();
  std::error_code ec;
  const bool exists = fs::exists(path, ec);
  if (exists && fs::file_size(path, ec) > 0) {
    auto text = ReadTextFile(path);
    if (!text.ok()) return text.status();
    const std::string old_header = text->substr(0, text->find('\n'));
    if (old_header != header) {
      if (absl::StartsWith(header, absl::StrCat(old_header, ","))) {
        if (absl::Status s = Widen(path, *text, header); !s.ok()) return s;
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
        if (ec)
          return absl::InternalError(
              absl::StrCat("cannot move ", path, " aside to ", kept, ": ", ec.message()));
        if (note)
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
