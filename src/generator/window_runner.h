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
  // this domain's tokens, the context of the next window; its root ends at `last_position` [3] with root rotation
  // `last_rotation` [3], on which the next window is re-anchored.
  void continue_from(const tokenizers::PartTokens& tokens, const torch::Tensor& last_position,
                     const torch::Tensor& last_rotation);

  // Window `w` (the next one) over `segment`, the condition of its context and new frames: its new frames.
  MotionClip run(const Condition& segment, const WindowSpan& w, const Extras& extras = {});

  const WindowTimes& times() const { return times_; }
  const tokenizers::PartTokens& tokens() const { return all_; }
  const std::set<std::string>& paths() const { return paths_; }
  const std::vector<std::string>& parts() const { return parts_; }

 private:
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
  std::set<std::string> paths_;                  // the decode paths its windows ran
};

}  // namespace ude2::generator
