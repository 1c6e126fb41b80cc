// Reconstruction quality of a tokenizer on a set of clips (paper Table 4 and Fig. 12), two ways:
//   tiled: each clip is cut into consecutive tiles of `window` frames (the last one masked where the clip ends),
//     every tile is encoded and decoded and re-anchored at the ground truth's root in the tile's first frame;
//   whole clip: each clip is encoded and decoded in one piece (the model is convolutional) with one anchor, the
//     clip's first frame, so drift of the root over the whole clip counts (what a user of the tokens sees).
// The part's joints are compared after forward kinematics through the skeleton (the other parts keep their ground
// truth). The whole-clip reconstructions can be kept (reconstruction FID: report.h).
#pragma once

#include <cstdint>
#include <vector>

#include <torch/types.h>

#include "metrics/metrics.h"
#include "motion/clip.h"
#include "tokenizers/tokenizer.h"

namespace ude2::tokenizers {

// MPJPE split in two: where the body is and how it is posed.
struct ErrorSplit {
  double root = 0;  // root trajectory error: mean distance of the root joint (joint 0), metres
  double pose = 0;  // root-relative pose error: MPJPE of the part's joints after subtracting each one's root, metres
};

struct TokenizerReport {
  metrics::JointErrors errors;              // tiled: metres, metres/frame, metres/frame^2
  metrics::JointErrors whole;               // whole clips, one anchor each
  ErrorSplit split, whole_split;            // tiled and whole-clip MPJPE split into trajectory and pose
  std::vector<std::string> joint_names;     // the part's joints
  std::vector<double> joint_mpjpe;          // tiled MPJPE of each, metres
  std::vector<MotionClip> reconstructions;  // whole-clip reconstructions (with keep_reconstructions only)
  double reconstruction = 0;                // L1 of the normalised global representation (the a3 term of Eq. 2)
  metrics::CodeUsage usage;                 // codes used by the set's tokens
  torch::Tensor counts;                     // [K] token counts over the set
  int64_t clips = 0;
  int64_t frames = 0;  // valid frames evaluated
};

// `window` <= 0 uses the tokenizer's training-free default of 64 frames; `batch_size` tiles per forward.
TokenizerReport evaluate_tokenizer(Tokenizer& tokenizer, const std::vector<MotionClip>& clips, int64_t window,
                                   int64_t batch_size = 32, bool keep_reconstructions = false);

}  // namespace ude2::tokenizers
