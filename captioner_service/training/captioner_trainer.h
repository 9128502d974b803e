// Trains the embedded default captioner: a tiny Florence-2 (same architecture, small sizes) on the
// household environment's frames and their ground-truth descriptions, teacher-forced cross-entropy
// plus a training-only dense presence loss (see aux_weight). Writes a standard Hugging Face folder
// that FlorenceCaptioner (and Florence2ModelImpl::FromFolder) reads.
#pragma once

#include <functional>
#include <string>
#include <vector>

#include "absl/status/status.h"

namespace viper::captioner_service {

struct CaptionerTrainOptions {
  std::string out_dir;
  // The tiny model's input, width x height (the real Florence-2 uses 768 x 768). 128 x 128 gives
  // 8 x 8 image tokens; crowded receptacles (4+ kinds of object in a row), where most of the
  // misses were, need them. With the other defaults, 3,000 steps reached P/R 0.879 / 0.868 at 128,
  // 0.821 / 0.818 at 128 x 80 and 0.776 / 0.789 at 96; in 9.25 minutes (window 6) 128 gave
  // 0.902 / 0.908 (3,757 steps) against 96's 0.914 / 0.899 (7,334), seed 5. Earlier, with a weaker
  // model, 96 had done as well per step as 128. 144 px with a stem stride of 6 (96's token grids)
  // gave 0.896 / 0.886 in 9.25 minutes. Non-square sizes work (the processor, grids and config
  // follow width x height).
  int image_width = 128;
  int image_height = 128;
  // Wall-clock budget of the optimisation loop; with collecting the frames (~20 s) and saving, a
  // run of the defaults takes under 10 minutes.
  double minutes = 9.25;
  int max_steps = 1000000;
  int batch_size = 32;  // 48 (with lr 1.8e-3): 0.888 / 0.891 in 4,220 steps; 16: worse (0.85)
  // Without the presence loss 2e-3 stalled on the text prior; with it 1.5e-3 and 6e-4 did alike,
  // and 2.5e-3 learnt slower (caption loss 0.63 against 0.30 at step 1,800).
  double learning_rate = 1.5e-3;
  // Train-split games whose frames form the dataset: all 3,553 (23,426 frames, collected in ~14 s
  // on two threads). With 700 (5,423 frames) the model fit the train frames (P 0.91, R 0.94) far
  // better than valid_unseen (0.70, 0.70). At 4,600 steps, 2,000 games (13,861 frames) gave
  // valid_unseen P/R 0.88 / 0.86, 20,000 frames 0.88 / 0.88, and 7,106 games (44,410 frames, the
  // split generated twice: see FrameCollectionOptions::max_games) no more, 0.88 / 0.88.
  int max_games = 3553;
  // Weight of the auxiliary presence loss: multi-label BCE of a linear head over each projected
  // image token against the entity types the renderer drew in that token's grid cell (the mean
  // token: in the whole frame). It gives the vision tower a direct, localised signal; the head is
  // used only while training and is not saved. 3 did worse than 1.
  double aux_weight = 1.0;
  // The presence loss is dense (per grid cell, from the renderer's entity masks) on the image
  // tokens and on the raw features of DaViT stages aux_first_stage..2 (3 = image tokens only).
  // The learning rate is held, then decays (cosine) to 0 over this last fraction of the budget.
  double decay_fraction = 0.25;
  int aux_first_stage = 3;  // 1 (stages 1 and 2 too) did far worse
  // Not kept: an instance-count head (0/1/2/3+ of each type, from the mean token) against the
  // commonest error ("a baseball bat and a tennis racket" for "two baseball bats"): with 4,2,2,1
  // strides, weight 1 slowed the caption loss (0.42 vs 0.26 at step 2,250), weight 0.2 ended at
  // P/R 0.76 / 0.74 against 0.84 / 0.83 without it.
  // DaViT stage widths (last = projector input) and blocks per stage. Stage 0 without blocks: its
  // blocks at stride 4 took most of the step time; a wider stage-0 conv costs little.
  std::vector<int64_t> vision_dims = {32, 32, 64, 128};
  std::vector<int64_t> vision_depths = {0, 1, 1, 1};
  // Patch-embedding strides of the four stages; Florence-2's are 4, 2, 2, 2 (768 px -> 24 x 24
  // image tokens). A stride of 1 in the last stage keeps 8 x 8 tokens at 128 px (6 x 6 at 96).
  // At 96 px:
  // In 9 minutes on two cores (two threads): P/R 0.85 / 0.85, 3,981 steps; 4,2,2,2 with libtorch's
  // own threads had given 0.74 / 0.76 (3,705 steps). Given 27.6 minutes (7,613 steps) 4,2,2,1
  // reached 0.91 / 0.90.
  std::vector<int64_t> vision_strides = {4, 2, 2, 1};
  // DaViT window attention size: 8 fits the 16 x 16 and 8 x 8 grids of 128 px exactly; 6 padded
  // them to 18 x 18 and 12 x 12, and its steps took ~25% longer (128 px: 0.902 / 0.908 in 3,757
  // steps against window 8's 0.925 / 0.926 in 4,836, seed 5).
  int window_size = 8;
  // DaViT MLP width / stage width. Florence-2's is 4; in 9.25 minutes 4 gave P/R 0.83 / 0.84
  // (4,059 steps, a slow spell of this VM), 2 gave 0.88 / 0.89 (4,760) and 1 0.88 / 0.89 (4,838,
  // also in a slow spell, exact match 0.77 against 0.76): the steps are ~20% and ~25% cheaper.
  double vision_mlp_ratio = 1.0;
  int text_heads = 4;          // attention heads of the BART encoder and decoder (width 128)
  // BART encoder layers (over the image tokens and the prompt) and decoder layers. In 9.25
  // minutes 2 and 2 gave P/R 0.89 / 0.89 (4,900 steps), 1 and 2 0.915 / 0.896 (5,384), 1 and 1
  // 0.914 / 0.893 (6,361 steps at ~87 ms against ~114); as the default at 96 px, seeds 1 to 5 gave
  // 0.928 / 0.903, 0.898 / 0.891, 0.903 / 0.901, 0.894 / 0.885, 0.908 / 0.884. With 1 and 1, a second stage-3 DaViT block
  // (--vision-depths 0,1,1,2) did worse: 0.88 / 0.87 in 4,825 steps (a slow spell).
  // No encoder layer (the decoder cross-attends to the projected image tokens and the embedded
  // prompt): ~15% cheaper steps at 96 px; in 9.25 minutes seed 5 went from 0.908 / 0.884 (5,780
  // steps) to 0.914 / 0.899 (7,334) and seed 4 from 0.894 / 0.885 (5,676) to 0.902 / 0.883 (6,337).
  int text_encoder_layers = 0;
  int text_decoder_layers = 1;
  int vision_head_dim = 16;    // DaViT channels per attention head (and per channel group)
  double vision_lr_scale = 1.0;  // learning rate of the vision side (tower, projector, head) / text's
  // Not kept: drawing half of each batch in proportion to the frames' last caption losses. At
  // 4,600 steps it fitted the train frames better (P/R 0.93 / 0.96 against 0.91 / 0.94) but not
  // valid_unseen (0.86 / 0.86 against 0.88 / 0.86).
  // > 0: the saved weights are an exponential moving average of the trained ones, updated after
  // every step with this decay (0.999 averages over about the last 1,000 steps). With one encoder
  // and one decoder layer 0.999 moved P/R from 0.914 / 0.893 to 0.925 / 0.889.
  double ema_decay = 0.0;
  // Not kept (seed 1, 9.25 minutes, against 0.928 / 0.903 without): weighting the caption loss 3x
  // on the words of object names and the word after each (which decides whether a list goes on)
  // gave P/R 0.900 / 0.900 (6,407 steps); label smoothing 0.1 gave 0.863 / 0.869 (6,106); a peak
  // learning rate of 2e-3 gave 0.869 / 0.878 (5,330 steps, a slow spell); applying captioning's
  // repetition penalty (1.08) to the teacher-forced logits, so that the model learns what the
  // penalty will leave, gave 0.905 / 0.898 (6,029 steps).
  uint64_t seed = 1;
  // Worker threads: each computes the loss and gradients of 1/threads of every batch with one
  // intra-op thread, and their gradients are summed in a fixed order (data parallelism: the same
  // steps as one thread up to float rounding). libtorch's own two threads gained only 1.24x on
  // two cores, since most of the ops are too small for it to split.
  int threads = 2;
  // Not kept: bf16 autocast (oneDNN; this CPU has AVX512-BF16). A linear layer of this size ran
  // ~4x faster, but a two-thread step only ~5% (120 against 127 ms): the many small elementwise
  // ops stay. In 9 minutes it took 4,460 steps and reached P/R 0.84 / 0.83, below float32's
  // 0.85 / 0.85 in 3,981; with the decoder runs' varying shapes, oneDNN's kernel creation
  // failed (std::bad_array_new_length) when two threads created kernels at once.
  std::function<void(const std::string&)> progress;  // one line per report
};

absl::Status TrainTinyCaptioner(const CaptionerTrainOptions& options);

// Frames sorted by target length, longest first, split into at most three consecutive runs that
// the trainer decodes separately, each padded only to its own longest target (the longest is
// often ~3x the mean). Minimises frames x longest summed over runs plus pass_cost per run; returns
// the runs' starts (empty for no frames).
std::vector<size_t> DecoderLengthRuns(const std::vector<size_t>& lengths, double pass_cost);

}  // namespace viper::captioner_service
