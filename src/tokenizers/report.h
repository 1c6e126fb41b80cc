// `ude2-eval tokenizer`: a trained tokenizer checkpoint evaluated on a split of its own datasets, as a
// Markdown row, a JSON report and the paper's Fig. 12 (sorted code activation, log axis) as a PNG.
#pragma once

#include <functional>
#include <string>
#include <vector>

#include <torch/types.h>

#include "core/config.h"
#include "motion/clip.h"

namespace ude2::tokenizers {

struct TokenizerEvalRequest {
  std::string split = "test";  // train, val or test
  int64_t window = 0;          // tile length (0: the training window)
  int64_t max_clips = 0;       // clips of the split (0: all)
  std::string out_dir;         // where tokenizer_eval.json and activation.png go ("": nowhere)
  // Reconstruction FID (Table 4): embeds clips [N] -> [N, dim] in a motion AE's space (the caller loads it:
  // tokenizers sit below the evaluator models); empty: no FID. `embedder` names it in the report.
  std::function<torch::Tensor(const std::vector<MotionClip>&)> embed;
  std::string embedder;
};

struct TokenizerEvalResult {
  Json report;           // every figure, the checkpoint, step and split
  std::string markdown;  // header + one row
};

// `doc` is the checkpoint's config (with any --set overrides applied); `checkpoint` its directory.
TokenizerEvalResult evaluate_checkpoint(const std::string& checkpoint, const config::Document& doc,
                                        const TokenizerEvalRequest& request);

}  // namespace ude2::tokenizers
