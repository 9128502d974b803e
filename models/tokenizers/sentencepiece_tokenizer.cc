#include "models/tokenizers/sentencepiece_tokenizer.h"

#include <string_view>
#include <utility>

#include "absl/strings/str_cat.h"
#include "models/tokenizers/tokenizer_text.h"

namespace viper::models {

absl::StatusOr<std::unique_ptr<SentencePieceTokenizer>> SentencePieceTokenizer::FromFile(
    const std::string& path) {
  std::string error;
  auto sp = spm::Processor::LoadFile(path, &error);
  if (sp == nullptr) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": not a SentencePiece model: ", error));
  }
  return std::unique_ptr<SentencePieceTokenizer>(new SentencePieceTokenizer(std::move(sp)));
}

absl::StatusOr<std::unique_ptr<SentencePieceTokenizer>> SentencePieceTokenizer::FromSerialized(
    absl::string_view serialized, const std::string& name) {
  std::string error;
  auto sp = spm::Processor::LoadSerialized(std::string_view(serialized.data(), serialized.size()),
                                           &error);
  if (sp == nullptr) {
    return absl::InvalidArgumentError(absl::StrCat(name, ": not a SentencePiece model: ", error));
  }
  return std::unique_ptr<SentencePieceTokenizer>(new SentencePieceTokenizer(std::move(sp)));
}

std::vector<int32_t> SentencePieceTokenizer::Encode(absl::string_view text,
                                                    bool add_special_tokens) const {
  const std::string clean = SanitizeUtf8(text);
  std::vector<int32_t> ids;
  if (add_special_tokens && sp_->bos_id() >= 0) ids.push_back(sp_->bos_id());
  for (int id : sp_->Encode(clean)) ids.push_back(id);
  return ids;
}

std::string SentencePieceTokenizer::Decode(const std::vector<int32_t>& ids,
                                           bool skip_special_tokens) const {
  std::string out;
  std::vector<int> run;
  const auto flush = [&] {
    if (!run.empty()) out += sp_->Decode(run);
    run.clear();
  };
  for (int32_t id : ids) {
    if (id < 0 || id >= sp_->size()) continue;
    if (sp_->IsControl(id)) {
      flush();
      if (!skip_special_tokens) out += sp_->IdToPiece(id);
      continue;
    }
    run.push_back(id);
  }
  flush();
  return SanitizeUtf8(out);
}

std::string SentencePieceTokenizer::IdToToken(int32_t id) const {
  if (id < 0 || id >= sp_->size()) return "";
  return sp_->IdToPiece(id);
}

int32_t SentencePieceTokenizer::TokenToId(absl::string_view token) const {
  const std::string_view piece(token.data(), token.size());
  const int id = sp_->PieceToId(piece);
  // PieceToId answers unk_id for unknown pieces; only the unk piece itself maps there.
  if (id == sp_->unk_id() && sp_->IdToPiece(id) != piece) return -1;
  return id;
}

}  // namespace viper::models
