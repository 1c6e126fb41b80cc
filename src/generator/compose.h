// Compose and edit (docs/compose.md): one generation in which the body parts, the time spans or the user's own
// motion each follow their own source, on the windows schedule of synthesis.h.
//
//   part-routed  each group of parts follows its own signal (the torso the music, the hands the speech). The
//                groups are generated in turn, a group whose domain holds only its own parts first. A later
//                group's domain may hold parts an earlier group made (the speech domain has a torso): with
//                `couple` those parts' tokens are imposed (GenerateOptions::forced) as the earlier group's motion
//                re-tokenized by this domain's tokenizers, so with joint part streams the hands read the torso
//                that will be shown; with own part streams a part reads only its own tokens and the result is
//                the splice of single-signal generations by construction. couple = false: the splice itself.
//                Every part's joints come out of its own group's generation, the root with the part that has it.
//   timeline     consecutive spans, each with its signal, one motion on one context: a span's first window takes
//                as decoder prefix the last context tokens of the motion so far (the previous span's tokens in
//                its own domain; where the domain changes, the last switch_context_tokens of the motion so far
//                re-tokenized by this span's tokenizers) and is re-anchored on its last root pose, as windows
//                are; no cross-fade of separate clips. A part the span's domain has
//                no head for (the hands under music or text) eases to the rest pose over `blend_seconds`, as the
//                single-signal generation of that domain leaves it.
//   edit         the input motion is tokenized by the signal's domain; the kept parts (every frame) and the
//                kept spans (every part) are imposed token by token, the rest is drawn under the signal. Kept
//                joints come out exactly as they went in (copied from the input, not decoded); where generated
//                frames meet kept ones, the generated side is blended onto the kept pose over `blend_seconds`.
//                A gap with kept motion after it (in-betweening) is generated with that motion in the memory
//                (GenerateOptions::suffix) when the decoder was trained for it (decoder.infill; `infill` auto),
//                else causally, its end blended onto the kept frame.
// Skeletons: the tokenizers involved must decode onto skeletons with the same joints by name (the synthetic world's
// speech tokenizers use BVH order, its music and text ones SMPL-X order, with other proportions); a part's
// rotations are carried by joint name (on_skeleton). The result is on the skeleton of the route with the root part
// (part-routed), of the first span (timeline), of the input (edit). Joints that differ: UserError (retarget first).
// Seams after a switch of tokenizers (a timeline's switch, an edit's gap after kept frames) are eased: the first
// window takes the pose offset to the frame it continues, faded out over blend_seconds (WindowRunner::continue_from);
// measured in docs/compose.md (a switch's velocity jump from 11 to 2.5 times the ground truth's).
#pragma once

#include <cstdint>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "data/dataset.h"
#include "generator/synthesis.h"
#include "motion/clip.h"

namespace ude2::generator {

// A driving signal: its domain (text | music | speech) and condition (a caption, or a waveform [N] at 16 kHz
// from the signal's own start, a speaker).
struct Signal {
  std::string domain;
  Condition condition;
  std::string label;  // for messages and tables (a file name, a caption)
};

struct PartRoute {
  std::vector<std::string> parts;  // body parts as the heads name them (expand_parts turns "hands" into both)
  Signal signal;
};

struct TimelineSpan {
  double begin = 0, end = 0;  // seconds; consecutive spans: end of one = begin of the next, the first at 0
  Signal signal;
};

struct KeepSpan {
  double begin = 0, end = 0;  // seconds of the input
};

struct ComposeOptions : SynthesisOptions {
  bool couple = true;                 // part-routed: impose the earlier groups' parts (false: the naive splice)
  double blend_seconds = 0.25;        // timeline: absent parts' ease to rest; edit: the generated side's seam blend
  std::string infill = "auto";        // edit gaps with kept motion after them: auto (suffix memory when the decoder
                                      // has decoder.infill) | on (UserError without it) | off (causal)
  int64_t switch_context_tokens = 2;  // timeline: the context of a span whose domain differs from the one before
                                      // (-1: context_tokens). Ours, measured in docs/compose.md: with the whole
                                      // context (10) a music span after speech scored MDSC-Acc 64.6 and BAS 0.403
                                      // against 83.1 and 0.560 with 2, at the same jump at the switch
};

struct ComposeResult {
  MotionClip clip;                                     // whole body on the tokenizers' skeleton
  std::vector<int64_t> switch_frames;                  // timeline: the first frame of every span after the first
  std::vector<std::pair<int64_t, int64_t>> generated;  // edit: [begin, end) frame ranges that were generated
  std::set<std::string> decode_paths;                  // DecodePath::label() of every generation
  std::string infill;  // edit: "suffix memory" | "causal" | "" (no gap with motion after it)
};

// The parts a checkpoint generates (union over its domains, head order), and "hands" expanded; UserError naming
// the part and listing the known ones.
std::vector<std::string> expand_parts(SynthesisModel& model, const std::vector<std::string>& names,
                                      const std::string& what);

// Part-routed generation of `seconds` (0: the shortest audio signal; text-only routes need it). UserError for a
// part twice or missing from every route's domain, a domain the model lacks, different skeletons.
ComposeResult compose_parts(SynthesisModel& model, const std::vector<PartRoute>& routes, double seconds,
                            const ComposeOptions& options);

// A timeline. UserError for spans that overlap or leave gaps, a span of a domain the model lacks, audio
// shorter than its span, a text span longer than the decoder's positions.
ComposeResult compose_timeline(SynthesisModel& model, const std::vector<TimelineSpan>& spans,
                               const ComposeOptions& options);

// Re-drive the user's motion (on the tokenizers' skeleton; io::read_motion, retargeted by the caller) under
// `signal`, keeping `keep_parts` and `keep_spans`. UserError for overlapping spans, a span past the input's
// end, a part the signal's domain lacks, nothing left to generate, an audio signal shorter than the input.
ComposeResult edit_motion(SynthesisModel& model, const MotionClip& input, const Signal& signal,
                          const std::vector<std::string>& keep_parts, const std::vector<KeepSpan>& keep_spans,
                          const ComposeOptions& options);

// `clip` on `target`, a skeleton with the same joint names in another order (and other proportions): each joint's
// local rotation by name (ude2's rest poses have no rest rotations, so a rotation means the same pose on both), the
// root translation as it is. UserError naming a joint `target` has and the clip lacks.
MotionClip on_skeleton(const MotionClip& clip, const Skeleton& target);

// The tokens of `clip` (on_skeleton onto the domain's) by `domain`'s tokenizers, every part, fitted to `n` tokens
// (the last repeated or the tail dropped).
tokenizers::PartTokens retokenize(SynthesisModel& model, const MotionClip& clip, const std::string& domain, int64_t n);

// "A-B[,C-D]" in seconds ("A-" or "A-end": to the input's end); UserError naming `what` and the piece.
std::vector<KeepSpan> parse_keep_spans(const std::string& text, const std::string& what);

}  // namespace ude2::generator
