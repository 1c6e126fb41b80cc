// ude2-generate --stream: audio in as it is recorded, motion frames out as they are made.
//
// Input (io::PcmStreamReader): 16 kHz mono 16-bit PCM, raw (s16le) or with a WAV header, from stdin ("-"), a
// pipe, or a file that grows (followed until it has not grown for `idle_s`). Output (io::BvhStreamWriter for
// BVH): "-", BVH text on stdout, the HIERARCHY and `Frame Time:` first and a frame line per motion frame as each
// window is made (a stream has no `Frames:` count); a FILE.bvh, written once the stream ends with the bytes
// write_bvh gives for the whole clip (the frames wait in a side file); or FILE.npz / FILE.smplx.npz: one
// numbered npz per window in the one motion layout or SMPL-X (FILE_00000.npz, ... / FILE_00000.smplx.npz, ...).
// Latency of a frame: from the arrival of the audio sample at the frame's time to the frame's write.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "generator/synthesis.h"

namespace ude2::cli {

// A scripted switch of the signal (--stream-switch; ude2-serve's "switch" message does it live): once the stream's
// audio reaches `at_s` seconds, `domain` with `base` (its speaker) drives the rest (StreamingSynthesis::switch_signal).
struct StreamSwitch {
  double at_s = 0;
  std::string domain;
  Condition base;
};

struct StreamIo {
  std::string input;                   // "-" (stdin) or a path
  std::string output;                  // "-" (BVH on stdout), FILE.bvh, FILE.npz or FILE.smplx.npz
  double idle_s = 1.0;                 // a growing file has ended once it has not grown for this long
  std::vector<StreamSwitch> switches;  // in time order
};

struct StreamReport {
  int64_t samples = 0, frames = 0, windows = 0;
  std::vector<double> latency_ms;  // per frame
  double compute_s = 0;            // time spent generating (not waiting for audio)
  double wall_s = 0;               // from the first byte read to the last frame written
};

// Run the stream to its end. UserError for a malformed header or a WAV that is not 16 kHz mono 16-bit.
StreamReport run_stream(generator::StreamingSynthesis& stream, const StreamIo& io);

// "stream: ..." summary lines (latency median and p95, real-time factor).
std::string describe(const StreamReport& r, double fps);

}  // namespace ude2::cli
