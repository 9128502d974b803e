// std-only wrapper around libsentencepiece. Debian's <sentencepiece_processor.h> declares
// `absl::string_view` as an alias of std::string_view, which collides with Abseil's own class,
// so only sentencepiece_shim.cc may include it, and it includes no Abseil header.
#ifndef VIPER_MODELS_TOKENIZERS_SENTENCEPIECE_SHIM_H_
#define VIPER_MODELS_TOKENIZERS_SENTENCEPIECE_SHIM_H_

#include <memory>
#include <string>
#include <string_view>
#include <vector>

namespace viper::models::spm {

class Processor {
 public:
  // Null with *error set when the model does not load.
  static std::unique_ptr<Processor> LoadFile(const std::string& path, std::string* error);
  static std::unique_ptr<Processor> LoadSerialized(std::string_view bytes, std::string* error);
  ~Processor();

  std::vector<int> Encode(std::string_view text) const;
  std::string Decode(const std::vector<int>& ids) const;
  std::string IdToPiece(int id) const;
  int PieceToId(std::string_view piece) const;
  bool IsControl(int id) const;
  int size() const;
  int bos_id() const;
  int eos_id() const;
  int pad_id() const;
  int unk_id() const;

 private:
  struct Impl;
  explicit Processor(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace viper::models::spm

#endif  // VIPER_MODELS_TOKENIZERS_SENTENCEPIECE_SHIM_H_
