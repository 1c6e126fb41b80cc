// Video rendering speed: drawing the shaded figure (cairo) and encoding (x264 + AAC + mp4) at 640 x 480, for one
// panel and for three side by side, on a 10 s SMPL-X clip with sound. Prints a Markdown table of medians.
//
// usage: ude2-bench-render [REPETITIONS (default 5)] [THREADS (default 1)]
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <unistd.h>
#include <vector>

#include <torch/torch.h>

#include "core/error.h"
#include "core/runtime.h"
#include "motion/skeleton.h"
#include "render/video.h"

namespace {

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

// 10 s at 30 fps of SMPL-X with every joint swinging (all 55 joints move: the fingers' capsules too).
ude2::MotionClip swinging(double seconds, uint64_t seed) {
  torch::manual_seed(seed);
  ude2::MotionClip c;
  c.skeleton = ude2::smplx55();
  c.fps = 30;
  const int64_t t = static_cast<int64_t>(seconds * 30), j = c.skeleton.num_joints();
  const auto time = (torch::arange(t).to(torch::kFloat) / 30).view({t, 1, 1});
  c.rotations = (0.3 * torch::sin(time * (1 + torch::rand({1, j, 3}) * 4) + torch::rand({1, j, 3}) * 6)).contiguous();
  c.root_translation = torch::zeros({t, 3});
  c.root_translation.select(1, 0).copy_(time.view({t}) * 0.5);
  c.root_translation.select(1, 1).fill_(static_cast<float>(ude2::standing_height(c.skeleton)));
  return c;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    const int reps = argc > 1 ? std::max(1, std::atoi(argv[1])) : 5;
    const int threads = argc > 2 ? std::max(1, std::atoi(argv[2])) : 1;
    ude2::runtime::set_threads(threads);
    const std::string out = "/tmp/ude2-bench-render-" + std::to_string(::getpid()) + ".mp4";
    const auto audio = torch::sin(torch::arange(441000).to(torch::kFloat) * (2 * M_PI * 220 / 44100)) * 0.2;
    std::printf("Rendering 10 s at 30 fps (300 frames), SMPL-X 55 joints, 640 x 480 per panel, x264 veryfast crf 20 "
                "+ AAC; median of %d runs, %d LibTorch thread(s) (x264 picks its own)\n\n",
                reps, threads);
    std::printf("| panels | size | draw (frames/s) | encode + mux (frames/s) | end to end (frames/s) | file (kB) |\n"
                "|---|---|---:|---:|---:|---:|\n");
    for (int panels : {1, 3}) {
      std::vector<ude2::render::VideoPanel> ps;
      for (int p = 0; p < panels; ++p) ps.push_back({swinging(10, 7 + p), "panel " + std::to_string(p), "bench"});
      std::vector<double> draw, encode, total;
      double kb = 0;
      for (int r = 0; r < reps; ++r) {
        const auto t0 = std::chrono::steady_clock::now();
        const auto s = ude2::render::write_video(ps, out, audio, 44100);
        const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        draw.push_back(s.frames / s.render_seconds);
        encode.push_back(s.frames / s.encode_seconds);
        total.push_back(s.frames / secs);
        FILE* f = std::fopen(out.c_str(), "rb");
        if (f) {
          std::fseek(f, 0, SEEK_END);
          kb = std::ftell(f) / 1024.0;
          std::fclose(f);
        }
      }
      std::printf("| %d | %dx480 | %.0f | %.0f | %.0f | %.0f |\n", panels, 640 * panels, median(draw), median(encode),
                  median(total), kb);
      std::fflush(stdout);
    }
    std::remove(out.c_str());
    return 0;
  } catch (const ude2::UserError& e) {
    std::fprintf(stderr, "%s\n", e.what());
    return ude2::kExitUser;
  }
}
