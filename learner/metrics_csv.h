// The learner's per-update metrics table (runs/<name>/metrics.csv), kept one table across versions.
#pragma once

#include <fstream>
#include <string>

#include "absl/status/statusor.h"

namespace viper::learner {

// Opens `path` for appending rows under `header` (no trailing newline), writing the header when
// the file is new or empty. A file from an older version whose header is a prefix of `header`
// (columns were appended since) is first rewritten atomically with the new header and its rows
// padded with empty cells, so a resumed run stays one table for CSV readers. A file with any other
// header is kept, renamed to `path.<n>.old`, and a new table started. `note` (may be null) says
// which of these happened, for the log; it stays empty when nothing had to change.
absl::StatusOr<std::ofstream> OpenMetricsCsv(const std::string& path, const std::string& header,
                                             std::string* note);

}  // namespace viper::learner
