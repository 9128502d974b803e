// Must not include any Abseil header: see sentencepiece_shim.h.
#include "models/tokenizers/sentencepiece_shim.h"

#include <sentencepiece_processor.h>

#include <utility>

namespace viper::models::spm {

struct Processor::Impl {
  sentencepiece::SentencePieceProcessor sp;
};

Processor::Processor(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Processor::~Processor() = default;

std::unique_ptr<Processor> Processor::LoadFile(const std::string& path, std::string* error) {
  auto impl = std::make_unique<Impl>();
  const auto status = impl->sp.Load(path);
  if (!status.ok()) {
    *error = status.ToString();
    return nullptr;
  }
  return std::unique_ptr<Processor>(new Processor(std::move(impl)));
}

std::unique_ptr<Processor> Processor::LoadSerialized(std::string_view bytes, std::string* error) {
  auto impl = std::make_unique<Impl>();
  const auto status = impl->sp.LoadFromSerializedProto(bytes);
  if (!status.ok()) {
    *error = status.ToString();
    return nullptr;
  }
  return std::unique_ptr<Processor>(new Processor(std::move(impl)));
}

std::vector<int> Processor::Encode(std::string_view text) const {
  std::vector<int> ids;
  if (!impl_->sp.Encode(text, &ids).ok()) ids.clear();  // Fails only on an unloaded model.
  return ids;
}

std::string Processor::Decode(const std::vector<int>& ids) const {
  std::string text;
  if (!impl_->sp.Decode(ids, &text).ok()) text.clear();
  return text;
}

std::string Processor::IdToPiece(int id) const { return impl_->sp.IdToPiece(id); }
int Processor::PieceToId(std::string_view piece) const { return impl_->sp.PieceToId(piece); }
bool Processor::IsControl(int id) const { return impl_->sp.IsControl(id); }
int Processor::size() const { return impl_->sp.GetPieceSize(); }
int Processor::bos_id() const { return impl_->sp.bos_id(); }
int Processor::eos_id() const { return impl_->sp.eos_id(); }
int Processor::pad_id() const { return impl_->sp.pad_id(); }
int Processor::unk_id() const { return impl_->sp.unk_id(); }

}  // namespace viper::models::spm
