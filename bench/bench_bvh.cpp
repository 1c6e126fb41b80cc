// BVH loading benchmark: every Bandai-Namco clip, parse + conversion + FK with ude2, and parse with assimp's
// BVH importer (when built with assimp) in the same run. Prints a Markdown table of medians over repetitions.
//
// usage: ude2-bench-bvh [DATA_DIR (default ../shared/data)] [REPETITIONS (default 5)] [THREADS (default: all)]

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <string>
#include <thread>
#include <vector>

#include <torch/torch.h>

#include "core/error.h"
#include "core/fs.h"
#include "io/bvh.h"
#include "motion/fk.h"

#ifdef UDE2_HAVE_ASSIMP
#include <assimp/Importer.hpp>
#include <assimp/scene.h>
#endif

namespace {

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

// Median wall time of `reps` runs of `f`.
double time_median(int reps, const std::function<void()>& f) {
  std::vector<double> secs;
  for (int r = 0; r < reps; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    f();
    secs.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  return median(secs);
}

struct Row {
  std::string name;
  double seconds;
};

}  // namespace

int main(int argc, char** argv) {
  try {
    const std::string data = argc > 1 ? argv[1] : "../shared/data";
    const int reps = argc > 2 ? std::max(1, std::atoi(argv[2])) : 5;
    const int threads = argc > 3 ? std::max(1, std::atoi(argv[3]))
                                 : std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
    at::set_num_threads(threads);

    const std::string dir = data + "/bandai-namco-2/data";
    if (!ude2::fs::is_directory(dir)) {
      std::fprintf(stderr, "%s: not a directory, expected the Bandai-Namco clips (pass the data directory)\n",
                   dir.c_str());
      return ude2::kExitUser;
    }
    std::vector<std::string> files;
    for (const auto& e : std::filesystem::directory_iterator(dir)) {
      if (e.path().extension() == ".bvh") files.push_back(e.path().string());
    }
    std::sort(files.begin(), files.end());
    double bytes = 0;
    for (const auto& f : files) bytes += static_cast<double>(std::filesystem::file_size(f));

    // Frame count once (also warms the page cache so every loader reads from memory).
    int64_t frames = 0;
    for (const auto& f : files) frames += ude2::io::read_bvh_data(f).num_frames;

    std::vector<Row> rows;
    double checksum = 0;
    rows.push_back({"ude2 read_bvh + joint_positions (parse, Euler->axis-angle, FK)", time_median(reps, [&] {
                      for (const auto& f : files) {
                        const auto clip = ude2::io::read_bvh(f);
                        checksum += ude2::joint_positions(clip)[0][1][1].item<float>();
                      }
                    })});
    rows.push_back({"ude2 read_bvh (parse + MotionClip)", time_median(reps, [&] {
                      for (const auto& f : files) checksum += ude2::io::read_bvh(f).num_frames();
                    })});
    rows.push_back({"ude2 read_bvh_data (parse only)", time_median(reps, [&] {
                      for (const auto& f : files) checksum += ude2::io::read_bvh_data(f).num_frames;
                    })});
#ifdef UDE2_HAVE_ASSIMP
    // assimp builds a node tree and one aiAnimation with per-node position and rotation (quaternion) keys: it
    // parses and converts Euler angles per key, but computes no global joint positions (no FK).
    // One Importer per file: assimp 5.2's BVH loader keeps the previous file's nodes in a reused Importer and
    // then reads each frame with the channels of both skeletons, failing at the end of every file after the
    // first ("Unexpected end of file while trying to read a float"), so it never built those scenes.
    int64_t assimp_ok = 0;
    std::string assimp_error;
    rows.push_back({"assimp Importer::ReadFile (parse + keys, no FK)", time_median(reps, [&] {
                      for (const auto& f : files) {
                        Assimp::Importer importer;
                        const aiScene* scene = importer.ReadFile(f, 0);
                        if (scene && scene->mNumAnimations > 0) ++assimp_ok;
                        else if (assimp_error.empty()) assimp_error = f + ": " + importer.GetErrorString();
                      }
                    })});
    if (assimp_ok != static_cast<int64_t>(files.size()) * reps)
      std::printf("note: assimp loaded %lld of %lld files; first failure: %s\n\n", static_cast<long long>(assimp_ok),
                  static_cast<long long>(files.size() * reps), assimp_error.c_str());
#endif

    std::printf("BVH loading: %zu Bandai-Namco clips, %.1f MB, %lld frames; median of %d runs, %d threads\n\n",
                files.size(), bytes / 1e6, static_cast<long long>(frames), reps, threads);
    std::printf("| loader | median s | clips/s | MB/s | frames/s |\n|---|---:|---:|---:|---:|\n");
    for (const auto& r : rows) {
      std::printf("| %s | %.3f | %.0f | %.1f | %.0f |\n", r.name.c_str(), r.seconds, files.size() / r.seconds,
                  bytes / 1e6 / r.seconds, frames / r.seconds);
    }
#ifdef UDE2_HAVE_ASSIMP
    std::printf("\nratio (assimp time / ude2 time): parse only %.2fx, with MotionClip %.2fx, with FK %.2fx\n",
                rows[3].seconds / rows[2].seconds, rows[3].seconds / rows[1].seconds,
                rows[3].seconds / rows[0].seconds);
#else
    std::printf("\n(assimp not found at build time: no comparison)\n");
#endif
    std::fprintf(stderr, "checksum %g\n", checksum);
    return 0;
  } catch (const ude2::UserError& e) {
    std::fprintf(stderr, "%s\n", e.what());
    return ude2::kExitUser;
  }
}
