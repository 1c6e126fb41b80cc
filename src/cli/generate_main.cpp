// ude2-generate: generate motion from a trained generator checkpoint.
#include <iostream>

#include "cli/common.h"
#include "core/checkpoint.h"

int main(int argc, char** argv) {
  CLI::App app{"ude2-generate: turn text, music or speech into torso and hand motion with a trained generator."};
  std::string checkpoint, text, music, speech, out = "out", format = "bvh";
  int64_t num = 1, seed = 1, speaker = -1;
  app.add_option("--checkpoint", checkpoint, "generator checkpoint or run directory")->required();
  auto* t = app.add_option("--text", text, "caption to animate");
  auto* m = app.add_option("--music", music, "music file (wav, flac, ogg, mp3)");
  auto* s = app.add_option("--speech", speech, "speech file (wav, flac, ogg, mp3)");
  t->excludes(m)->excludes(s);
  m->excludes(s);
  app.add_option("--speaker", speaker, "speaker id for speech");
  app.add_option("--num", num, "samples per condition")->check(CLI::Range(int64_t{1}, int64_t{1000}));
  app.add_option("--seed", seed, "sampling seed");
  app.add_option("--out", out, "output directory");
  app.add_option("--format", format, "bvh or npz")->check(CLI::IsMember({"bvh", "npz"}));
  return ude2::cli::run_main(app, argc, argv, [&] {
    if (text.empty() && music.empty() && speech.empty())
      throw ude2::UserError("one condition is required: --text, --music or --speech");
    const std::string dir = ude2::resolve_checkpoint(checkpoint, "best");
    const auto state = ude2::read_checkpoint_state(dir);
    // Model kinds that generate motion register here as they land; anything else is the user's mistake.
    throw ude2::UserError(dir + ": checkpoint of model kind '" + state.kind +
                          "' cannot generate motion (expected a generator checkpoint)");
    return 0;
  });
}
