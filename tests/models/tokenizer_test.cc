#include "models/tokenizers/tokenizer.h"

#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "models/tokenizers/hf_tokenizer.h"
#include "models/tokenizers/sentencepiece_tokenizer.h"
#include "models/tokenizers/wordlevel_builder.h"
#include "nlohmann/json.hpp"

namespace viper::models {
namespace {

using json = nlohmann::json;
using ::testing::ElementsAre;
using ::testing::HasSubstr;
namespace fs = std::filesystem;

constexpr char kFetchHint[] =
    "unpack the reference vocabularies with: tools/tokenizer-reference/unpack_vocabs.sh "
    "build/test_vocabs   (run from the repository root, or set VIPER_TEST_VOCABS to the folder)";

std::string SourceDir() {
  const char* dir = std::getenv("VIPER_SOURCE_DIR");
  return dir != nullptr ? dir : ".";
}

std::string VocabDir() {
  const char* dir = std::getenv("VIPER_TEST_VOCABS");
  return dir != nullptr ? dir : SourceDir() + "/build/test_vocabs";
}

std::string ReadText(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

void WriteText(const std::string& path, const std::string& text) {
  fs::create_directories(fs::path(path).parent_path());
  std::ofstream(path, std::ios::binary) << text;
}

// A fresh folder under the test temp dir.
std::string TempDir(const std::string& name) {
  // The pid keeps concurrent runs (several build trees, ctest -j) apart.
  const fs::path dir =
      fs::path(::testing::TempDir()) / absl::StrCat("viper_tok_", getpid(), "_", name);
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir.string();
}

// Loads a reference vocabulary; fails the test (never skips) when it has not been fetched.
std::unique_ptr<Tokenizer> LoadReference(const std::string& name, const std::string& file) {
  const std::string path = absl::StrCat(VocabDir(), "/", name, "/", file);
  if (!fs::exists(path)) {
    ADD_FAILURE() << "missing reference vocabulary " << path << "; " << kFetchHint;
    return nullptr;
  }
  auto tok = LoadTokenizer(path);
  if (!tok.ok()) {
    ADD_FAILURE() << tok.status();
    return nullptr;
  }
  return std::move(tok).value();
}

std::vector<int32_t> Ids(const json& j) { return j.get<std::vector<int32_t>>(); }

// ------------------------------------------------------------------ reference fixtures

struct Vocabulary {
  const char* name;
  const char* file;
  // HF's legacy Llama/Mistral layout prepends "▁" to every section after a special token, so
  // "<s>x" decodes as "<s> x"; such strings are left out of the round trip.
  bool legacy_sections = false;
};

void PrintTo(const Vocabulary& v, std::ostream* os) { *os << v.name; }

class ReferenceTest : public ::testing::TestWithParam<Vocabulary> {
 protected:
  void SetUp() override {
    const std::string fixture_path =
        absl::StrCat(SourceDir(), "/tests/fixtures/tokenizers/", GetParam().name, ".expected.json");
    const std::string text = ReadText(fixture_path);
    ASSERT_FALSE(text.empty()) << "missing fixture " << fixture_path;
    fixture_ = json::parse(text);
    tok_ = LoadReference(GetParam().name, GetParam().file);
    ASSERT_NE(tok_, nullptr);
  }

  json fixture_;
  std::unique_ptr<Tokenizer> tok_;
};

TEST_P(ReferenceTest, EncodesLikeTheReferenceEncoder) {
  const json& cases = fixture_["cases"];
  ASSERT_GE(cases.size(), 200u);
  int failures = 0;
  for (const json& c : cases) {
    const std::string text = c["text"].get<std::string>();
    const auto with = tok_->Encode(text, true);
    const auto without = tok_->Encode(text, false);
    if (with != Ids(c["ids"]) || without != Ids(c["ids_no_special"])) {
      if (++failures <= 10) {
        ADD_FAILURE() << "text " << json(text).dump() << "\n  expected "
                      << absl::StrJoin(Ids(c["ids"]), ",") << "\n  got      "
                      << absl::StrJoin(with, ",") << "\n  no-special expected "
                      << absl::StrJoin(Ids(c["ids_no_special"]), ",") << "\n  got      "
                      << absl::StrJoin(without, ",");
      }
    }
  }
  EXPECT_EQ(failures, 0) << "of " << cases.size() << " strings (" << fixture_["reference"] << ")";
}

TEST_P(ReferenceTest, DecodeInvertsEncode) {
  int failures = 0;
  for (const json& c : fixture_["cases"]) {
    const std::string text = c["text"].get<std::string>();
    if (GetParam().legacy_sections &&
        (absl::StrContains(text, "<s>") || absl::StrContains(text, "</s>") ||
         absl::StrContains(text, "<unk>"))) {
      continue;
    }
    const std::string back = tok_->Decode(tok_->Encode(text, false), false);
    if (back != text && ++failures <= 10) {
      ADD_FAILURE() << json(text).dump() << " decoded as " << json(back).dump();
    }
  }
  EXPECT_EQ(failures, 0);
}

INSTANTIATE_TEST_SUITE_P(Vocabularies, ReferenceTest,
                         ::testing::Values(Vocabulary{"llama3_1", "tokenizer.json"},
                                           Vocabulary{"gpt2", "tokenizer.json"},
                                           Vocabulary{"mistral", "tokenizer.model"},
                                           Vocabulary{"mistral_hf", "tokenizer.json", true},
                                           Vocabulary{"mistral_v1", "tokenizer.model"},
                                           Vocabulary{"mistral_v3", "tokenizer.model"}),
                         [](const auto& info) { return std::string(info.param.name); });

// ------------------------------------------------------------------ special tokens

TEST(Llama3Tokenizer, SpecialTokens) {
  auto tok = LoadReference("llama3_1", "tokenizer.json");
  ASSERT_NE(tok, nullptr);
  EXPECT_EQ(tok->vocab_size(), 128256);
  EXPECT_EQ(tok->bos_id(), 128000);
  EXPECT_EQ(tok->eos_id(), 128009);  // tokenizer_config.json: <|eot_id|>.
  EXPECT_EQ(tok->pad_id(), -1);
  EXPECT_EQ(tok->TokenToId("<|begin_of_text|>"), 128000);
  EXPECT_EQ(tok->IdToToken(128009), "<|eot_id|>");
  EXPECT_EQ(tok->TokenToId("Ġworld"), 1917);
  EXPECT_EQ(tok->TokenToId("no such token"), -1);
  EXPECT_EQ(tok->IdToToken(-5), "");
  EXPECT_THAT(tok->Encode("Hello world", true), ElementsAre(128000, 9906, 1917));
  EXPECT_THAT(tok->Encode("", true), ElementsAre(128000));
  EXPECT_THAT(tok->Encode("Hi<|eot_id|>", false), ElementsAre(13347, 128009));
  const std::vector<int32_t> ids = {128000, 9906, 1917, 128009};
  EXPECT_EQ(tok->Decode(ids, false), "<|begin_of_text|>Hello world<|eot_id|>");
  EXPECT_EQ(tok->Decode(ids, true), "Hello world");
  // Digits go in groups of three.
  EXPECT_THAT(tok->Encode("1234567", false), ElementsAre(4513, 10961, 22));
}

TEST(Gpt2Tokenizer, SpecialTokensAndBadUtf8) {
  auto tok = LoadReference("gpt2", "tokenizer.json");
  ASSERT_NE(tok, nullptr);
  EXPECT_EQ(tok->vocab_size(), 50257);
  EXPECT_EQ(tok->bos_id(), 50256);
  EXPECT_EQ(tok->eos_id(), 50256);
  EXPECT_EQ(tok->pad_id(), -1);
  EXPECT_THAT(tok->Encode("Hello world", true), ElementsAre(15496, 995));
  EXPECT_THAT(tok->Encode("a<|endoftext|>b", true), ElementsAre(64, 50256, 65));
  EXPECT_EQ(tok->Decode({64, 50256, 65}, true), "ab");
  // Invalid UTF-8 reads as U+FFFD; a partial byte sequence decodes to U+FFFD.
  EXPECT_EQ(tok->Encode("x\xFFy", false), tok->Encode("x\xEF\xBF\xBDy", false));
  EXPECT_EQ(tok->Decode({tok->TokenToId("ðŁ")}, false), "\xEF\xBF\xBD");
}

TEST(MistralTokenizer, SentencePieceBosAndControls) {
  auto tok = LoadReference("mistral", "tokenizer.model");
  ASSERT_NE(tok, nullptr);
  EXPECT_EQ(tok->vocab_size(), 32000);
  EXPECT_EQ(tok->bos_id(), 1);
  EXPECT_EQ(tok->eos_id(), 2);
  EXPECT_EQ(tok->pad_id(), -1);
  // mistral-tokenizer-js's own examples.
  EXPECT_THAT(tok->Encode("Hello world!", true), ElementsAre(1, 22557, 1526, 28808));
  EXPECT_THAT(tok->Encode("           grabbed", true), ElementsAre(1, 17422, 13300));
  EXPECT_THAT(tok->Encode("\xF0\x9F\xA6\x99", false), ElementsAre(28705, 243, 162, 169, 156));
  EXPECT_THAT(tok->Encode("", true), ElementsAre(1));
  EXPECT_EQ(tok->Decode({1, 22557, 1526, 28808, 2}, true), "Hello world!");
  EXPECT_EQ(tok->Decode({1, 22557, 1526, 28808, 2}, false), "<s>Hello world!</s>");
  EXPECT_EQ(tok->TokenToId("<unk>"), 0);
  EXPECT_EQ(tok->TokenToId("\xE2\x96\x81the"), 272);
  EXPECT_EQ(tok->TokenToId("surely-not-a-piece"), -1);
  EXPECT_EQ(tok->IdToToken(13), "<0x0A>");
}

// The genuine Mistral-7B-v0.1 tokenizer.model (mistral-common's v1): the same pieces and ids as the
// model rebuilt from mistral-tokenizer-js, and SentencePiece's own metadata.
TEST(MistralGenuineTokenizer, V1MatchesTheRebuiltModel) {
  auto genuine = LoadReference("mistral_v1", "tokenizer.model");
  auto rebuilt = LoadReference("mistral", "tokenizer.model");
  ASSERT_NE(genuine, nullptr);
  ASSERT_NE(rebuilt, nullptr);
  EXPECT_EQ(genuine->vocab_size(), 32000);
  EXPECT_EQ(genuine->bos_id(), 1);
  EXPECT_EQ(genuine->eos_id(), 2);
  EXPECT_EQ(genuine->pad_id(), -1);
  int differing_pieces = 0;
  for (int32_t id = 0; id < genuine->vocab_size(); ++id) {
    differing_pieces += genuine->IdToToken(id) != rebuilt->IdToToken(id);
  }
  EXPECT_EQ(differing_pieces, 0);
  EXPECT_THAT(genuine->Encode("Hello world!", true), ElementsAre(1, 22557, 1526, 28808));
}

// v3 (Mistral-7B-Instruct-v0.3): 32768 pieces; the instruction markers are control pieces, which
// SentencePiece never matches in text.
TEST(MistralGenuineTokenizer, V3ControlPieces) {
  auto tok = LoadReference("mistral_v3", "tokenizer.model");
  ASSERT_NE(tok, nullptr);
  EXPECT_EQ(tok->vocab_size(), 32768);
  EXPECT_EQ(tok->TokenToId("[INST]"), 3);
  EXPECT_EQ(tok->TokenToId("[/INST]"), 4);
  EXPECT_THAT(tok->Encode("Hello world!", true), ElementsAre(1, 23325, 2294, 29576));
  EXPECT_NE(tok->Encode("[INST]", false), std::vector<int32_t>{3});
}

TEST(MistralHfTokenizer, LegacyLayoutDecodes) {
  auto tok = LoadReference("mistral_hf", "tokenizer.json");
  ASSERT_NE(tok, nullptr);
  EXPECT_EQ(tok->bos_id(), 1);
  EXPECT_EQ(tok->eos_id(), 2);
  EXPECT_THAT(tok->Encode("Hello world!", true), ElementsAre(1, 22557, 1526, 28808));
  // ByteFallback + Fuse + Strip rebuild bytes and drop the prepended space.
  const std::string text = "tab\there \xF0\x9F\xA6\x99 ok\n";
  EXPECT_EQ(tok->Decode(tok->Encode(text, true), true), text);
}

TEST(Tokenizers, ConcurrentEncodeMatchesSerial) {
  auto tok = LoadReference("gpt2", "tokenizer.json");
  ASSERT_NE(tok, nullptr);
  std::vector<std::string> texts;
  for (int i = 0; i < 200; ++i)
    texts.push_back(absl::StrCat("take mug ", i, " from shelf ", i % 7));
  std::vector<std::vector<int32_t>> serial;
  for (const auto& t : texts) serial.push_back(tok->Encode(t, true));
  std::vector<std::thread> threads;
  std::vector<int> mismatches(4, 0);
  for (int k = 0; k < 4; ++k) {
    threads.emplace_back([&, k] {
      for (size_t i = 0; i < texts.size(); ++i) {
        if (tok->Encode(texts[(i + k * 50) % texts.size()], true) !=
            serial[(i + k * 50) % texts.size()]) {
          ++mismatches[k];
        }
      }
    });
  }
  for (auto& t : threads) t.join();
  EXPECT_THAT(mismatches, ElementsAre(0, 0, 0, 0));
}

// ------------------------------------------------------------------ hand-built files

// BPE over plain characters with WhitespaceSplit, RobertaProcessing and a few added tokens.
constexpr char kTinyBpe[] = R"({
  "version": "1.0",
  "added_tokens": [
    {"id": 7, "content": "<s>", "special": true, "normalized": false,
     "lstrip": false, "rstrip": false, "single_word": false},
    {"id": 8, "content": "</s>", "special": true, "normalized": false,
     "lstrip": false, "rstrip": false, "single_word": false},
    {"id": 9, "content": "<x>", "special": false, "normalized": false,
     "lstrip": true, "rstrip": true, "single_word": false},
    {"id": 10, "content": "cc", "special": false, "normalized": false,
     "lstrip": false, "rstrip": false, "single_word": true}
  ],
  "normalizer": null,
  "pre_tokenizer": {"type": "WhitespaceSplit"},
  "post_processor": {"type": "RobertaProcessing", "sep": ["</s>", 8], "cls": ["<s>", 7],
                     "trim_offsets": true, "add_prefix_space": false},
  "decoder": null,
  "model": {"type": "BPE", "dropout": null, "unk_token": "<unk>", "fuse_unk": true,
            "byte_fallback": false,
            "vocab": {"<unk>": 0, "a": 1, "b": 2, "c": 3, "ab": 4, "abc": 5, "bc": 6,
                      "<s>": 7, "</s>": 8},
            "merges": ["a b", ["ab", "c"], "b c"]}
})";

std::unique_ptr<HfTokenizer> FromJsonOrDie(const std::string& text) {
  auto tok = HfTokenizer::FromJson(text, "test.json", {});
  EXPECT_TRUE(tok.ok()) << tok.status();
  return tok.ok() ? std::move(tok).value() : nullptr;
}

TEST(TinyBpe, MergesByRank) {
  auto tok = FromJsonOrDie(kTinyBpe);
  ASSERT_NE(tok, nullptr);
  EXPECT_THAT(tok->Encode("abc", false), ElementsAre(5));  // a b -> ab, ab c -> abc.
  EXPECT_THAT(tok->Encode("bc", false), ElementsAre(6));
  EXPECT_THAT(tok->Encode("cab", false), ElementsAre(3, 4));
  EXPECT_THAT(tok->Encode("abdd", false), ElementsAre(4, 0));  // fuse_unk: one <unk> for "dd".
  EXPECT_THAT(tok->Encode("abc bc", true), ElementsAre(7, 5, 6, 8));
  EXPECT_EQ(tok->bos_id(), 7);
  EXPECT_EQ(tok->eos_id(), 8);
  EXPECT_EQ(tok->vocab_size(), 11);
  // No decoder: tokens joined by spaces; special tokens skippable.
  EXPECT_EQ(tok->Decode({7, 5, 6, 8}, true), "abc bc");
  EXPECT_EQ(tok->Decode({7, 5, 8}, false), "<s> abc </s>");
}

TEST(TinyBpe, AddedTokenOptions) {
  auto tok = FromJsonOrDie(kTinyBpe);
  ASSERT_NE(tok, nullptr);
  // lstrip / rstrip swallow the spaces around <x>; without them "ab" would stay whole anyway.
  EXPECT_THAT(tok->Encode("ab  <x>  c", false), ElementsAre(4, 9, 3));
  EXPECT_THAT(tok->Encode("ab<x>c", false), ElementsAre(4, 9, 3));
  // single_word: "cc" only counts as a whole word.
  EXPECT_THAT(tok->Encode("cc", false), ElementsAre(10));
  EXPECT_THAT(tok->Encode("a cc b", false), ElementsAre(1, 10, 2));
  EXPECT_THAT(tok->Encode("acc", false), ElementsAre(1, 3, 3));
  // Special-token text splits out before the model runs.
  EXPECT_THAT(tok->Encode("ab</s>ab", false), ElementsAre(4, 8, 4));
  EXPECT_TRUE(tok->IsSpecial(8));
  EXPECT_FALSE(tok->IsSpecial(9));
}

TEST(TinyBpe, IgnoreMergesAndByteFallback) {
  json j = json::parse(kTinyBpe);
  j["model"]["merges"] = json::array({"a b"});  // "abc" is unreachable by merges.
  auto plain = FromJsonOrDie(j.dump());
  ASSERT_NE(plain, nullptr);
  EXPECT_THAT(plain->Encode("abc", false), ElementsAre(4, 3));
  j["model"]["ignore_merges"] = true;  // Llama-3: a word in the vocab is taken whole.
  auto whole = FromJsonOrDie(j.dump());
  ASSERT_NE(whole, nullptr);
  EXPECT_THAT(whole->Encode("abc", false), ElementsAre(5));

  json fb = json::parse(kTinyBpe);
  fb["model"]["byte_fallback"] = true;
  fb["model"]["vocab"]["<0x64>"] = 11;  // 'd'
  fb["decoder"] = json::parse(R"({"type": "Sequence", "decoders": [
      {"type": "ByteFallback"}, {"type": "Fuse"}]})");
  auto bytes = FromJsonOrDie(fb.dump());
  ASSERT_NE(bytes, nullptr);
  EXPECT_THAT(bytes->Encode("abd", false), ElementsAre(4, 11));
  EXPECT_THAT(bytes->Encode("abe", false), ElementsAre(4, 0));  // No byte token for 'e'.
  EXPECT_EQ(bytes->Decode({4, 11}, false), "abd");
}

TEST(TinyBpe, SplitPatternWithLookAhead) {
  json j = json::parse(kTinyBpe);
  // Llama-3's whitespace rule: a run of spaces leaves its last space to the next word.
  j["pre_tokenizer"] =
      json::parse(R"({"type": "Split", "pattern": {"Regex": "\\s+(?!\\S)|\\s+|\\S+"},
                                       "behavior": "Isolated", "invert": false})");
  j["model"]["vocab"][" "] = 11;
  j["model"]["vocab"]["  "] = 12;
  j["model"]["merges"] = json::array({"a b"});
  j["model"]["merges"].push_back(json::array({" ", " "}));
  auto tok = FromJsonOrDie(j.dump());
  ASSERT_NE(tok, nullptr);
  // "ab   a" -> "ab", "  ", " a".
  EXPECT_THAT(tok->Encode("ab   a", false), ElementsAre(4, 12, 11, 1));
}

TEST(TinyWordLevel, WhitespacePreTokenizer) {
  constexpr char kJson[] = R"({
    "version": "1.0", "added_tokens": [], "normalizer": null,
    "pre_tokenizer": {"type": "Whitespace"}, "post_processor": null, "decoder": null,
    "model": {"type": "WordLevel", "unk_token": "<unk>",
              "vocab": {"<unk>": 0, "go": 1, "to": 2, "mug": 3, "1": 4, "!": 5}}})";
  auto tok = FromJsonOrDie(kJson);
  ASSERT_NE(tok, nullptr);
  EXPECT_THAT(tok->Encode("go to mug 1!", true), ElementsAre(1, 2, 3, 4, 5));
  EXPECT_THAT(tok->Encode("go to cup 2?!", true), ElementsAre(1, 2, 0, 0, 0));
  EXPECT_EQ(tok->Decode({1, 2, 3}, false), "go to mug");
  EXPECT_EQ(tok->bos_id(), -1);
}

// ------------------------------------------------------------------ errors

TEST(TokenizerErrors, GarbledJsonNamesTheFile) {
  const std::string dir = TempDir("garbled");
  WriteText(dir + "/tokenizer.json", "{\"model\": [1, 2");
  auto tok = LoadTokenizer(dir);
  ASSERT_FALSE(tok.ok());
  EXPECT_EQ(tok.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(tok.status().message(), HasSubstr(dir + "/tokenizer.json"));
  EXPECT_THAT(tok.status().message(), HasSubstr("not valid JSON"));
}

absl::Status ErrorFor(const std::function<void(json*)>& edit) {
  json j = json::parse(kTinyBpe);
  edit(&j);
  auto tok = HfTokenizer::FromJson(j.dump(), "bad/tokenizer.json", {});
  return tok.ok() ? absl::OkStatus() : tok.status();
}

TEST(TokenizerErrors, FieldsAreNamed) {
  absl::Status s = ErrorFor([](json* j) { j->erase("model"); });
  EXPECT_THAT(s.message(), HasSubstr("bad/tokenizer.json: model"));

  s = ErrorFor([](json* j) { (*j)["model"]["merges"][1] = "a zz"; });
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr("bad/tokenizer.json: model.merges[1]"));
  EXPECT_THAT(s.message(), HasSubstr("zz"));

  s = ErrorFor([](json* j) { (*j)["model"]["merges"][0] = 42; });
  EXPECT_THAT(s.message(), HasSubstr("model.merges[0]"));

  s = ErrorFor([](json* j) { (*j)["model"]["vocab"]["b"] = "two"; });
  EXPECT_THAT(s.message(), HasSubstr("model.vocab.b"));

  s = ErrorFor([](json* j) { (*j)["model"]["unk_token"] = "<missing>"; });
  EXPECT_THAT(s.message(), HasSubstr("model.unk_token"));

  s = ErrorFor([](json* j) { (*j)["added_tokens"][2].erase("content"); });
  EXPECT_THAT(s.message(), HasSubstr("added_tokens[2].content"));

  s = ErrorFor([](json* j) {
    (*j)["pre_tokenizer"] = {
        {"type", "Split"}, {"pattern", {{"Regex", "(unclosed"}}}, {"behavior", "Isolated"}};
  });
  EXPECT_THAT(s.message(), HasSubstr("pre_tokenizer.pattern.Regex"));
  EXPECT_THAT(s.message(), HasSubstr("(unclosed"));

  s = ErrorFor([](json* j) { (*j)["post_processor"]["cls"] = "oops"; });
  EXPECT_THAT(s.message(), HasSubstr("post_processor.cls"));
}

TEST(TokenizerErrors, UnsupportedKindsAreUnimplemented) {
  struct Case {
    std::function<void(json*)> edit;
    std::string kind;
    std::string field;
  };
  const std::vector<Case> cases = {
      {[](json* j) { (*j)["model"]["type"] = "Unigram"; }, "Unigram", "model.type"},
      {[](json* j) {
         (*j)["normalizer"] = {{"type", "NFKC"}};
       },
       "NFKC", "normalizer.type"},
      {[](json* j) {
         (*j)["pre_tokenizer"] = {{"type", "Punctuation"}};
       },
       "Punctuation", "pre_tokenizer.type"},
      {[](json* j) {
         (*j)["decoder"] = {{"type", "WordPiece"}};
       },
       "WordPiece", "decoder.type"},
      {[](json* j) {
         (*j)["post_processor"] = {{"type", "Mystery"}};
       },
       "Mystery", "post_processor.type"},
      {[](json* j) {
         (*j)["pre_tokenizer"] = {
             {"type", "Split"}, {"pattern", {{"String", " "}}}, {"behavior", "Shuffle"}};
       },
       "Shuffle", "pre_tokenizer.behavior"},
  };
  for (const Case& c : cases) {
    const absl::Status s = ErrorFor(c.edit);
    EXPECT_EQ(s.code(), absl::StatusCode::kUnimplemented) << s;
    EXPECT_THAT(s.message(), HasSubstr("bad/tokenizer.json: " + c.field));
    EXPECT_THAT(s.message(), HasSubstr(c.kind));
  }
}

TEST(TokenizerErrors, MissingOrBadFiles) {
  auto missing = LoadTokenizer("/nonexistent/tokenizer/folder");
  EXPECT_EQ(missing.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(missing.status().message(), HasSubstr("/nonexistent/tokenizer/folder"));

  const std::string empty = TempDir("empty");
  auto none = LoadTokenizer(empty);
  EXPECT_EQ(none.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(none.status().message(), HasSubstr("tokenizer.json or tokenizer.model"));

  const std::string bad = TempDir("badmodel");
  WriteText(bad + "/tokenizer.model", "definitely not a protobuf");
  auto sp = LoadTokenizer(bad);
  EXPECT_EQ(sp.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(sp.status().message(), HasSubstr(bad + "/tokenizer.model"));

  const std::string cfg = TempDir("badconfig");
  ASSERT_TRUE(WriteWordLevelTokenizerJson(cfg + "/tokenizer.json", {"go"}).ok());
  WriteText(cfg + "/tokenizer_config.json", R"({"bos_token": "<nope>"})");
  auto conf = LoadTokenizer(cfg);
  EXPECT_THAT(conf.status().message(), HasSubstr("bos_token"));
  EXPECT_THAT(conf.status().message(), HasSubstr("<nope>"));
}

// ------------------------------------------------------------------ WordLevel builder

TEST(WordLevelBuilder, RoundTripThroughLoadTokenizer) {
  const std::string dir = TempDir("wordlevel");
  const std::vector<std::string> words = {"go",  "to",   "countertop", "1",    "take",
                                          "mug", "from", "go",         "Next", "Action:"};
  ASSERT_TRUE(WriteWordLevelTokenizerJson(dir + "/tokenizer.json", words).ok());

  // The layout HF tokenizers deserializes.
  const json j = json::parse(ReadText(dir + "/tokenizer.json"));
  EXPECT_EQ(j["version"], "1.0");
  EXPECT_EQ(j["model"]["type"], "WordLevel");
  EXPECT_EQ(j["model"]["unk_token"], "<unk>");
  EXPECT_EQ(j["model"]["vocab"].size(), 13u);  // 4 specials + 9 distinct words.
  EXPECT_EQ(j["pre_tokenizer"]["type"], "WhitespaceSplit");
  EXPECT_EQ(j["post_processor"]["type"], "TemplateProcessing");
  EXPECT_EQ(j["added_tokens"].size(), 4u);
  EXPECT_TRUE(j["truncation"].is_null());

  auto loaded = LoadTokenizer(dir);
  ASSERT_TRUE(loaded.ok()) << loaded.status();
  const Tokenizer& tok = **loaded;
  EXPECT_EQ(tok.pad_id(), 0);
  EXPECT_EQ(tok.bos_id(), 1);
  EXPECT_EQ(tok.eos_id(), 2);
  EXPECT_EQ(tok.TokenToId("<unk>"), 3);
  EXPECT_EQ(tok.vocab_size(), 13);
  EXPECT_EQ(tok.TokenToId("go"), 4);
  EXPECT_EQ(tok.TokenToId("Action:"), 12);
  EXPECT_THAT(tok.Encode("go to  countertop 1\n", true), ElementsAre(1, 4, 5, 6, 7));
  EXPECT_THAT(tok.Encode("take fork", false), ElementsAre(8, 3));
  EXPECT_THAT(tok.Encode("Next Action: take mug from countertop 1</s>", false),
              ElementsAre(11, 12, 8, 9, 10, 6, 7, 2));
  EXPECT_EQ(tok.Decode({1, 8, 9, 10, 6, 7, 2}, true), "take mug from countertop 1");
  EXPECT_EQ(tok.Decode({1, 8, 0}, false), "<s> take <pad>");
}

TEST(WordLevelBuilder, RejectsUnencodableWords) {
  EXPECT_THAT(BuildWordLevelTokenizerJson({"ok", "two words"}).status().message(),
              HasSubstr("\"two words\" contains whitespace"));
  EXPECT_THAT(BuildWordLevelTokenizerJson({""}).status().message(), HasSubstr("word 0"));
  EXPECT_THAT(BuildWordLevelTokenizerJson({"</s>"}).status().message(), HasSubstr("special token"));
  const absl::Status s = WriteWordLevelTokenizerJson("/tmp/unused.json", {"a\tb"});
  EXPECT_THAT(s.message(), HasSubstr("/tmp/unused.json"));
}

TEST(LoadTokenizer, PrefersTokenizerJsonInAFolder) {
  const std::string mistral = absl::StrCat(VocabDir(), "/mistral/tokenizer.model");
  ASSERT_TRUE(fs::exists(mistral)) << "missing " << mistral << "; " << kFetchHint;
  const std::string dir = TempDir("both");
  fs::copy_file(mistral, dir + "/tokenizer.model");
  auto sp = LoadTokenizer(dir);
  ASSERT_TRUE(sp.ok()) << sp.status();
  EXPECT_EQ((*sp)->vocab_size(), 32000);
  ASSERT_TRUE(WriteWordLevelTokenizerJson(dir + "/tokenizer.json", {"go"}).ok());
  auto hf = LoadTokenizer(dir);
  ASSERT_TRUE(hf.ok()) << hf.status();
  EXPECT_EQ((*hf)->vocab_size(), 5);
  // An explicit file path wins over the folder rule.
  auto explicit_sp = LoadTokenizer(dir + "/tokenizer.model");
  ASSERT_TRUE(explicit_sp.ok());
  EXPECT_EQ((*explicit_sp)->vocab_size(), 32000);
}

}  // namespace
}  // namespace viper::models
