// HF tokenizers post-processors (special tokens around an encoding) and decoders (tokens back
// to text), built from their tokenizer.json objects.
#ifndef VIPER_MODELS_TOKENIZERS_HF_PROCESSORS_H_
#define VIPER_MODELS_TOKENIZERS_HF_PROCESSORS_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "models/tokenizers/hf_json.h"
#include "nlohmann/json.hpp"

namespace viper::models {

class PostProcessor {
 public:
  virtual ~PostProcessor() = default;
  // Adds the special tokens of a single-sequence encoding.
  virtual void Process(std::vector<int32_t>* ids) const = 0;
  // The id placed first, -1 if none (a hint for bos_id when no config names it).
  virtual int32_t LeadingId() const { return -1; }
  // The id placed last, -1 if none (a hint for eos_id).
  virtual int32_t TrailingId() const { return -1; }
};

// Supports TemplateProcessing, RobertaProcessing, BertProcessing, ByteLevel, Sequence.
// Null JSON -> nullptr.
absl::StatusOr<std::unique_ptr<PostProcessor>> ParsePostProcessor(const nlohmann::json& j,
                                                                  const JsonLoc& loc);

class Decoder {
 public:
  virtual ~Decoder() = default;
  // HF's decode_chain: rewrites the token strings; the caller concatenates the result.
  virtual std::vector<std::string> DecodeChain(std::vector<std::string> tokens) const = 0;
};

// Supports ByteLevel, Metaspace, Replace, ByteFallback, Fuse, Strip, BPEDecoder, Sequence.
// Null JSON -> nullptr.
absl::StatusOr<std::unique_ptr<Decoder>> ParseDecoder(const nlohmann::json& j, const JsonLoc& loc);

}  // namespace viper::models

#endif  // VIPER_MODELS_TOKENIZERS_HF_PROCESSORS_H_
