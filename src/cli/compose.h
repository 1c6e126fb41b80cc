// ude2-generate's compose and edit modes (generator/compose.h, docs/compose.md): --part, --timeline, --edit with
// --keep / --keep-span. What the command line names is read and checked here; compose.h generates.
#pragma once

#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <torch/types.h>

#include "generator/compose.h"
#include "generator/unified.h"

namespace ude2::cli {

struct ComposeArgs {
  std::vector<std::string> parts;  // --part PART=SIGNAL:SOURCE, repeated
  std::string timeline;            // --timeline T.json
  std::string edit;                // --edit IN.bvh|npz
  std::string keep;                // --keep PARTS (comma-separated; "hands" is both)
  std::string keep_span;           // --keep-span A-B[,C-D]
  std::string infill = "auto";     // --infill auto|on|off
  double blend = 0.25;             // --blend SECONDS
  bool no_couple = false;          // --no-couple: part-routed as the splice of single-signal generations
  int64_t switch_context = 2;      // --switch-context N: a timeline span's context after a change of signal
  bool any() const { return !parts.empty() || !timeline.empty() || !edit.empty(); }
};

void add_compose_options(CLI::App& app, ComposeArgs& a);

// Before anything is loaded: one mode at a time, the files named exist, --keep / --keep-span only with --edit,
// the spans parse. `has_condition`: --text, --music or --speech was given (an edit's signal; not with --part or
// --timeline). UserError naming the flag.
void check_compose_args(const ComposeArgs& a, bool has_condition);

// A composition's motion and the audio track of its video (16 kHz mono, silence where no audio drives it; undefined
// for text alone), with a line describing it.
struct ComposeRun {
  generator::ComposeResult result;
  torch::Tensor audio;
  std::string summary;
};

// Run the mode `a` names. `edit_signal`: the condition of --text/--music/--speech (its domain in `edit_domain`) for
// --edit; `speaker` the speech routes' and spans' default speaker (-1: none).
ComposeRun run_compose(generator::SynthesisModel& model, const generator::LoadedGenerator& loaded, const ComposeArgs& a,
                       const generator::ComposeOptions& o, const Condition& edit_signal, const std::string& edit_domain,
                       double seconds, int64_t speaker);

}  // namespace ude2::cli
