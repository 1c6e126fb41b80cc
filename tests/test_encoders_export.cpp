// The TorchScript contract across the language boundary: scripts/export_encoders.py (run by Debian's python3-torch,
// /usr/bin/python3) writes a randomly initialised module of each modality's contract and a probe (a fixed input and
// the output Python computed for it); ude2 loads the file through the same code path as a user's config and must
// reproduce Python's numbers. Skips with a message where python3 has no torch.
// torch/script.h first: glog's CHECK (which it may pull in) must not replace Catch's.
#include <torch/script.h>
#include <torch/torch.h>

#include <catch2/catch.hpp>

#include <cmath>

#include "core/error.h"
#include "encoders/encoders.h"
#include "helpers.h"
#include "io/npy.h"

using namespace ude2::encoders;
using ude2::Condition;
using ude2::Domain;
using ude2::test::error_of;
using ude2::test::run_command;

namespace {

bool python_has_torch() {
  static const bool ok = run_command("/usr/bin/python3 -c 'import torch, numpy'").status == 0;
  return ok;
}

// Runs the export script's `random` exporter; returns its output (REQUIREs success).
std::string export_random(const std::string& kind, const std::string& out, int64_t dim, double rate,
                          const std::string& probe) {
  const auto r = run_command("/usr/bin/python3 scripts/export_encoders.py random --kind " + kind + " --out '" + out +
                             "' --output-dim " + std::to_string(dim) + " --frame-rate " + std::to_string(rate) +
                             " --seed 3 --probe '" + probe + "'");
  INFO(r.output);
  REQUIRE(r.status == 0);
  return r.output;
}

}  // namespace

TEST_CASE("[encoders] TorchScript files written by Python load in ude2 and give Python's numbers",
          "[encoders][python]") {
  if (!ude2::test::have_input(python_has_torch(), "Python's torch (/usr/bin/python3 with python3-torch)")) return;
  ude2::test::TempDir dir("export-py");

  SECTION("text: CLIP's contract") {
    const std::string file = dir.file("clip_text.pt"), probe = dir.file("text");
    const auto printed = export_random("text", file, 24, 50.0, probe);
    CHECK_THAT(printed, Catch::Contains("\"kind\": \"clip_torchscript\"") && Catch::Contains("\"output_dim\": 24"));
    const auto ids = ude2::io::read_npy(probe + "/input.npy");
    const auto expected = ude2::io::read_npy(probe + "/output.npy");
    REQUIRE(expected.sizes() == torch::IntArrayRef({2, 77, 24}));
    TorchScriptEncoderImpl enc(Domain::text, file, 24, 0.0, true, "encoders.text");
    const auto e = enc.encode_ids(ids.to(torch::kInt64));
    REQUIRE(e.states.sizes() == torch::IntArrayRef({2, 77, 24}));
    CHECK(e.mask.sum(1).equal(torch::tensor({4, 3}, torch::kInt64)));  // up to and including end of text
    CHECK(torch::allclose(e.states, expected.to(torch::kFloat32), 1e-5, 1e-6));
    CHECK_THAT(error_of([&] { TorchScriptEncoderImpl(Domain::text, file, 512, 0.0, true, "encoders.text"); }),
               Catch::Contains("expected [2, 77, 512] (encoders.text.output_dim = 512)"));
  }

  for (const auto& [kind, domain, dim, rate] :
       {std::tuple<std::string, Domain, int64_t, double>{"speech", Domain::speech, 16, 50.0},
        {"music", Domain::music, 12, 80.0}}) {
    DYNAMIC_SECTION(kind << ": waveform + lengths at " << rate << " states/s") {
      const std::string file = dir.file(kind + ".pt"), probe = dir.file(kind);
      const auto printed = export_random(kind, file, dim, rate, probe);
      CHECK_THAT(printed, Catch::Contains("\"kind\": \"torchscript\"") && Catch::Contains("\"frame_rate\":"));
      const auto wave = ude2::io::read_npy(probe + "/input.npy").to(torch::kFloat32);
      const auto lengths = ude2::io::read_npy(probe + "/lengths.npy").to(torch::kInt64);
      const auto expected = ude2::io::read_npy(probe + "/output.npy").to(torch::kFloat32);
      REQUIRE(wave.sizes() == torch::IntArrayRef({2, 16000}));
      REQUIRE(expected.size(2) == dim);

      // Through the config path a user takes: kind torchscript, the file, its width and rate.
      AudioEncoderOptions o = domain == Domain::speech ? default_speech_options() : default_music_options();
      o.kind = "torchscript";
      o.path = file;
      o.output_dim = dim;
      o.frame_rate = rate;
      o.frozen = true;
      o.num_speakers = 0;
      auto enc = make_audio_encoder(domain, o, "encoders." + kind);
      std::vector<Condition> conds(2);
      for (int64_t b = 0; b < 2; ++b) {
        conds[b].domain = domain;
        conds[b].waveform = wave[b].narrow(0, 0, lengths[b].item<int64_t>()).contiguous();
      }
      const auto e = enc->forward({&conds[0], &conds[1]});
      // ude2 pads each batch to its longest clip, as the probe was: the real states must equal Python's.
      const int64_t valid0 = static_cast<int64_t>(std::ceil(16000 * rate / 16000.0));
      const int64_t valid1 = static_cast<int64_t>(std::ceil(9000 * rate / 16000.0));
      REQUIRE(e.states.size(2) == dim);
      CHECK(e.mask.sum(1).equal(torch::tensor({valid0, valid1}, torch::kInt64)));
      CHECK(torch::allclose(e.states[0].narrow(0, 0, valid0), expected[0].narrow(0, 0, valid0), 1e-5, 1e-6));
      CHECK(torch::allclose(e.states[1].narrow(0, 0, valid1), expected[1].narrow(0, 0, valid1), 1e-5, 1e-6));
      o.output_dim = dim + 1;
      const Domain d = domain;
      const std::string where = "encoders." + kind;
      CHECK_THAT(error_of([&] { make_audio_encoder(d, o, where); }),
                 Catch::Contains("(encoders." + kind + ".output_dim = " + std::to_string(dim + 1) + ")"));
    }
  }
}

TEST_CASE("[encoders] the export script refuses a bad request with a one-line reason", "[encoders][python]") {
  if (!ude2::test::have_input(python_has_torch(), "Python's torch (/usr/bin/python3 with python3-torch)")) return;
  const auto r = run_command("/usr/bin/python3 scripts/export_encoders.py random --kind video --out /tmp/x.pt "
                             "--output-dim 4");
  CHECK(r.status == 2);
  CHECK_THAT(r.output, Catch::Contains("invalid choice: 'video'"));
}
