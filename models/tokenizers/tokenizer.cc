#include "models/tokenizers/tokenizer.h"

#include <filesystem>
#include <system_error>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "models/tokenizers/hf_tokenizer.h"
#include "models/tokenizers/sentencepiece_tokenizer.h"

namespace viper::models {

absl::StatusOr<std::unique_ptr<Tokenizer>> LoadTokenizer(const std::string& path_or_folder) {
  namespace fs = std::filesystem;
  std::error_code ec;
  std::string file = path_or_folder;
  if (fs::is_directory(path_or_folder, ec)) {
    const fs::path dir(path_or_folder);
    if (fs::is_regular_file(dir / "tokenizer.json", ec)) {
      file = (dir / "tokenizer.json").string();
    } else if (fs::is_regular_file(dir / "tokenizer.model", ec)) {
      file = (dir / "tokenizer.model").string();
    } else {
      return absl::NotFoundError(
          absl::StrCat(path_or_folder, ": no tokenizer.json or tokenizer.model in folder"));
    }
  } else if (!fs::is_regular_file(path_or_folder, ec)) {
    return absl::NotFoundError(absl::StrCat(path_or_folder, ": no such tokenizer file or folder"));
  }
  if (absl::EndsWith(file, ".json")) {
    auto tok = HfTokenizer::FromFile(file);
    if (!tok.ok()) return tok.status();
    return std::unique_ptr<Tokenizer>(std::move(tok).value());
  }
  auto tok = SentencePieceTokenizer::FromFile(file);
  if (!tok.ok()) return tok.status();
  return std::unique_ptr<Tokenizer>(std::move(tok).value());
}

}  // namespace viper::models
