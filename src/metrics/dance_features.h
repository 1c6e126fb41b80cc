// AIST++'s FID_k, FID_g, Div_k and Div_g as Bailando (Li et al. 2022) computes them, read from its code
// (utils/features/kinetic.py, manual_new.py, utils.py and utils/metrics_new.py of lisiyao21/Bailando), written
// here. Pure functions of SMPL's 24 joint positions [T, 24, 3] (metres, y up, 60 fps, Bailando's joint order).
//
//   kinetic features [72]: per joint, over frames 1 .. T-1, the mean of the squared horizontal and of the squared
//     vertical speed averaged over a window of +-2 frames (frame time 1/60 s), and the mean norm of the averaged
//     acceleration, which Bailando computes as (v2 - v1) / dt with v1 = p[i] - p[i-1] / dt (its precedence, kept);
//   geometric ("manual") features [32]: the mean over frames 1 .. T-1 of 32 boolean relations of Mueller et al.
//     (a joint moving along or across a direction or plane, an angle within a range, a joint fast), thresholds in
//     units of Bailando's fixed humerus length, shoulder and hip widths, velocities at 1/120 s per frame (its
//     helpers' default, kept);
//   the protocol (calc_and_save_feats): the first 1200 frames, every joint minus frame 0's root;
//   the metrics (quantized_metrics): both sets normalised by the ground truth's mean and population std (+1e-10),
//     FID of each feature set, diversity = the mean Euclidean distance over all pairs of a set.
#pragma once

#include <torch/types.h>

namespace ude2::metrics {

// Positions [T, 24, 3] as Bailando's protocol reads them: at most `max_frames` frames, minus frame 0's root.
torch::Tensor bailando_positions(const torch::Tensor& joints, int64_t max_frames = 1200);

// [72] float32 and [32] float32. UserError for another shape or fewer than 2 frames.
torch::Tensor bailando_kinetic_features(const torch::Tensor& positions);
torch::Tensor bailando_manual_features(const torch::Tensor& positions);

struct DanceQuality {
  double fid_k = 0, fid_g = 0;        // generated against ground truth
  double div_k = 0, div_g = 0;        // of the generated set
  double div_k_gt = 0, div_g_gt = 0;  // of the ground truth
};

// Bailando's quantized_metrics from feature sets [N, 72] / [N, 32] (ground truth) and [M, 72] / [M, 32].
DanceQuality bailando_quality(const torch::Tensor& gt_kinetic, const torch::Tensor& gt_manual,
                              const torch::Tensor& kinetic, const torch::Tensor& manual);

// The columns of features [N, D] that do not vary over the rows (population std 0; all of them when N < 2).
// Bailando's normalisation divides those by 1e-10, so FID and Div grow with them: the callers warn.
int64_t constant_columns(const torch::Tensor& features);

// The mean Euclidean distance over all pairs of rows of [N, D] (N >= 2): Bailando's calculate_avg_distance.
double mean_pairwise_distance(const torch::Tensor& features);

}  // namespace ude2::metrics
