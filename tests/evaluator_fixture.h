// Tiny speech evaluators trained in a test (4 steps each): a motion autoencoder with the hands and a speaker-ID
// model on it, from a synthetic world's speech. Shared by the table tests.
#pragma once

#include <string>

#include "helpers.h"
#include "trainer_fixture.h"

namespace ude2::test {

// Trains `dir`/ae and `dir`/sid on the speech of the synthetic world at `world`.
inline void train_tiny_speech_evaluators(const TempDir& dir, const std::string& world) {
  const std::string data = R"("data": {"datasets": [{"kind": "synth", "root": ")" + world +
                           R"(", "domains": ["speech"]}], "domains": ["speech"], "batch_size": 8})";
  const std::string train = R"("train": {"max_steps": 4, "log_every": 4, "optimizer": {"kind": "adamw", "lr": 0.001}})";
  train_config(R"({"run": {"name": "ae", "seed": 1, "threads": 1, "log_level": "warn", "out_dir": ")" + dir.file("ae") +
               R"("}, )" + train +
               R"(, "model": {"kind": "motion_ae", "d_model": 16, "layers": 1, "heads": 2, "ff_dim": 32,
               "max_frames": 120, "min_frames": 30, "hands": true}, )" +
               data + "}");
  train_config(R"({"run": {"name": "sid", "seed": 1, "threads": 1, "log_level": "warn", "out_dir": ")" +
               dir.file("sid") + R"("}, )" + train + R"(, "model": {"kind": "speaker_id", "motion_ae": ")" +
               dir.file("ae") + R"(", "d": 16, "adapter_hidden": 32, "audio": {"kind": "builtin",
               "transformer": {"d_model": 16, "layers": 1, "heads": 2, "ff_dim": 32}}}, )" +
               data + "}");
}

}  // namespace ude2::test
