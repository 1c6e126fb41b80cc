// Plots of the paper (Fig. 11, Fig. 12) drawn with cairo and written as PNG (atomically: encoded in memory, then
// fs::write_file_atomic). Fonts are cairo's toy "sans"; colours are fixed so figures compare across runs.
#pragma once

#include <torch/types.h>

#include <string>
#include <vector>

namespace ude2::render {

// Pixel size of a plot.
struct PlotSize {
  int width = 800;   // pixels
  int height = 480;  // pixels
};

// Default sizes (what the three-argument calls produce).
inline constexpr PlotSize kHistogramSize{800, 480};
inline constexpr PlotSize kSimilaritySize{1000, 720};

// Paper Fig. 12: code activation. `counts[k]` is how often code k was used (any non-negative numbers:
// counts or rates). The codes are sorted by usage in descending order and drawn as bars over their rank
// (x: 1..K), with a logarithmic y axis (decade ticks labelled, minor ticks at 2..9 x 10^k). Codes never used
// cannot sit on a log axis: they get no bar, and the legend says how many codes are active ("active 412 / 512
// (80.5%)"). UserError: empty `counts`, a negative or non-finite entry, an unwritable `path`, or a size
// below 200 x 150.
void write_activation_histogram(const std::vector<double>& counts, const std::string& path, const std::string& title,
                                const PlotSize& size = kHistogramSize);

// Paper Fig. 11: pairwise similarity of N embeddings as a heat map (row i, column j = sim[i][j]), rows
// labelled "i  label" (long labels shortened with "..."), columns by index, a colour bar (viridis) on the
// right with its ticks. The colour range is [min, max] of `sim` (a constant matrix gets [v - 1, v + 1]).
// Cell values are printed inside the cells when N <= 12. UserError: `sim` not [N, N] with N >= 1,
// non-finite entries, labels.size() != N (an empty `labels` is allowed: rows get their index only),
// an unwritable `path`, or a size below 300 x 200.
void write_similarity_matrix(const torch::Tensor& sim, const std::vector<std::string>& labels, const std::string& path,
                             const std::string& title, const PlotSize& size = kSimilaritySize);

// The viridis colour at t in [0, 1] (clamped), as r, g, b in [0, 1]: interpolated between nine samples.
void viridis(double t, double& r, double& g, double& b);

}  // namespace ude2::render
