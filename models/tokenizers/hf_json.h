// Field access for tokenizer.json with errors that name the file and the JSON path.
#ifndef VIPER_MODELS_TOKENIZERS_HF_JSON_H_
#define VIPER_MODELS_TOKENIZERS_HF_JSON_H_

#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "nlohmann/json.hpp"

namespace viper::models {

// Where a JSON value sits: the file it came from and its path inside ("model.merges[3]").
struct JsonLoc {
  std::string file;
  std::string path;

  JsonLoc Field(absl::string_view key) const {
    return {file, path.empty() ? std::string(key) : absl::StrCat(path, ".", key)};
  }
  JsonLoc Index(size_t i) const { return {file, absl::StrCat(path, "[", i, "]")}; }
  std::string Where() const { return absl::StrCat(file, ": ", path.empty() ? "<root>" : path); }
};

inline absl::Status JsonError(const JsonLoc& loc, absl::string_view message) {
  return absl::InvalidArgumentError(absl::StrCat(loc.Where(), ": ", message));
}

inline absl::Status JsonUnimplemented(const JsonLoc& loc, absl::string_view what) {
  return absl::UnimplementedError(absl::StrCat(loc.Where(), ": unsupported ", what));
}

// j[key] must exist and be a string.
inline absl::StatusOr<std::string> JsonString(const nlohmann::json& j, absl::string_view key,
                                              const JsonLoc& loc) {
  const std::string k(key);
  if (!j.is_object() || !j.contains(k)) return JsonError(loc.Field(key), "missing string field");
  if (!j[k].is_string()) return JsonError(loc.Field(key), "expected a string");
  return j[k].get<std::string>();
}

// Optional string: `fallback` when absent or null.
inline absl::StatusOr<std::string> JsonOptString(const nlohmann::json& j, absl::string_view key,
                                                 const JsonLoc& loc, std::string fallback) {
  const std::string k(key);
  if (!j.is_object() || !j.contains(k) || j[k].is_null()) return fallback;
  if (!j[k].is_string()) return JsonError(loc.Field(key), "expected a string or null");
  return j[k].get<std::string>();
}

inline absl::StatusOr<bool> JsonOptBool(const nlohmann::json& j, absl::string_view key,
                                        const JsonLoc& loc, bool fallback) {
  const std::string k(key);
  if (!j.is_object() || !j.contains(k) || j[k].is_null()) return fallback;
  if (!j[k].is_boolean()) return JsonError(loc.Field(key), "expected true or false");
  return j[k].get<bool>();
}

inline absl::StatusOr<int64_t> JsonOptInt(const nlohmann::json& j, absl::string_view key,
                                          const JsonLoc& loc, int64_t fallback) {
  const std::string k(key);
  if (!j.is_object() || !j.contains(k) || j[k].is_null()) return fallback;
  if (!j[k].is_number_integer()) return JsonError(loc.Field(key), "expected an integer");
  return j[k].get<int64_t>();
}

// The "type" tag of a component object.
inline absl::StatusOr<std::string> JsonType(const nlohmann::json& j, const JsonLoc& loc) {
  if (!j.is_object()) return JsonError(loc, "expected an object");
  return JsonString(j, "type", loc);
}

}  // namespace viper::models

#endif  // VIPER_MODELS_TOKENIZERS_HF_JSON_H_
