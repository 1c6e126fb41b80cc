// One window after another of a long generation (synthesis.h's file comment): the tokens so far and the previous
// output's last root pose for the re-anchoring. Shared by synthesize(), StreamingSynthesis and compose.h's modes,
// which also continue a motion made elsewhere and impose tokens.
#pragma once

#include <cstdint>
#include <map>
#include <set>
#include <string>
#include <vector>

#include <torch/types.h>

#include "generator/synthesis.h"

namespace ude2::generator {

class WindowRunner {
 public:
  WindowRunner(SynthesisModel& m, const std::string& domain, const SynthesisOptions& o, int64_t sample);

  // What a window may carry besides its condition (compose.h): per part [new_tokens] ids imposed (-1: drawn),
  // and per part [S] kept tokens after its new ones (in-betweening, GenerateOptions::suffix).
  struct Extras {
    std::map<std::string, torch::Tensor> forced;
    std::map<std::string, torch::Tensor> suffix;
  };

  // Continue a motion made elsewhere: `tokens` (part -> [n], every part of this domain) are the motion so far in
  // this domain's tokens, the context of the next window; its root ends at `last_position` [3] with the pose
  // `last_pose` [J, 3] (this domain's skeleton; the root's rotation first), on which the next window is
  // re-anchored. `ease_frames` > 0: the next window's first frames also take the pose offset between `last_pose`
  // and its own decoding of that frame (the seam frame), fading out over that many frames, so that a motion
  // decoded by other tokenizers than the one before it starts where that one ended (a timeline's switch, an
  // edit's gap: the re-tokenized context decodes only close to the motion it came from).
  // `ease_skip` > 0: the pose to ease from is that of output frame ease_skip - 1 of the next window (an edit whose
  // kept frames reach into the window's first token: its first frames are replaced by kept ones), given as
  // `ease_pose` [J, 3] with its root position `ease_position` [3]; the offset then starts at frame ease_skip.
  void continue_from(const tokenizers::PartTokens& tokens, const torch::Tensor& last_position,
                     const torch::Tensor& last_pose, int64_t ease_frames = 0, int64_t ease_skip = 0,
                     const torch::Tensor& ease_pose = {}, const torch::Tensor& ease_position = {});

  // Window `w` (the next one) over `segment`, the condition of its context and new frames: its new frames.
  MotionClip run(const Condition& segment, const WindowSpan& w, const Extras& extras = {});

  const WindowTimes& times() const { return times_; }
  const tokenizers::PartTokens& tokens() const { return all_; }
  const std::set<std::string>& paths() const { return paths_; }
  const std::vector<std::string>& parts() const { return parts_; }

 private:
  // The window's tokens drawn (the tokens so far extended): context + new ids per part, to be decoded together.
  tokenizers::PartTokens draw(const Condition& segment, const WindowSpan& w, const Extras& extras);
  // The new frames' root turned and moved onto the previous output's last pose (see synthesis.h).
  void reanchor(const MotionClip& clip, int64_t keep_from, torch::Tensor& trans, torch::Tensor& rot) const;
  // continue_from's ease of the pose offset over the first new frames.
  void ease(const MotionClip& clip, int64_t keep_from, torch::Tensor& trans, torch::Tensor& rot);

  SynthesisModel& m_;
  std::string domain_;
  SynthesisOptions o_;
  int64_t sample_;
  std::vector<std::string> parts_;
  bool rooted_;
  int64_t count_ = 0;
  bool anchored_ = false;  // a previous pose to re-anchor on (a window ran, or continue_from)
  WindowTimes times_;
  tokenizers::PartTokens all_;                   // part -> ids so far [n]
  torch::Tensor last_position_, last_rotation_;  // previous output's last root position [3], rotation [3]
  torch::Tensor ease_pose_, ease_position_;      // continue_from's pose [J, 3] (and root [3]) to ease from
  int64_t ease_frames_ = 0, ease_skip_ = 0;
  std::set<std::string> paths_;  // the decode paths its windows ran
};

}  // namespace ude2::generator
