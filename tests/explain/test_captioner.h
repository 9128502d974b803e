// A tiny captioner for the explain tests: the project's trainer run for a few steps on two games,
// so it has the embedded default's architecture, tokenizer and processor (not its quality).
#pragma once

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <memory>
#include <string>

#include "absl/strings/str_cat.h"
#include "captioner_service/training/captioner_trainer.h"
#include "captioner_service/florence/florence_captioner.h"

namespace viper::explain::testing {

inline const std::string& TinyCaptionerDir() {
  static const std::string dir = [] {
    const std::string d =
        absl::StrCat(::testing::TempDir(), "/viper_explain_captioner_", ::getpid());
    std::filesystem::remove_all(d);
    captioner_service::CaptionerTrainOptions o;
    o.out_dir = d;
    o.max_games = 2;
    o.max_steps = 4;
    o.batch_size = 4;
    const absl::Status s = captioner_service::TrainTinyCaptioner(o);
    EXPECT_TRUE(s.ok()) << s;
    return d;
  }();
  return dir;
}

inline std::unique_ptr<captioner_service::FlorenceCaptioner> LoadTinyCaptioner() {
  auto c = captioner_service::FlorenceCaptioner::Load(TinyCaptionerDir());
  EXPECT_TRUE(c.ok()) << c.status();
  return c.ok() ? std::move(*c) : nullptr;
}

}  // namespace viper::explain::testing
