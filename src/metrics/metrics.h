// Evaluation metrics of the paper (section 4.3, Tables 1-4, Appendices A and B): functions over tensors.
//
// Conventions
//  - Inputs are CPU or CUDA tensors of any floating type; everything is computed in double precision on the CPU.
//  - Features are [N, D] (one row per sample). Labels are integer tensors [N] with values >= 0.
//  - Accuracies and R-precision are fractions in [0, 1]; the tables print them as percentages.
//  - Random metrics take a seed and draw with std::mt19937_64 (same seed, same number, on every platform
//    with libstdc++); figure repetition r of `repeat` uses seed + r.
//  - Bad input (wrong rank or sizes, too few samples, labels out of range) is a UserError naming the
//    argument, its shape and what was expected.
// Sources: ../shared/REFERENCE.md section 5 (the HumanML3D/T2M protocol, Bailando's BAS), the paper's
// Appendix A (text-motion alignment) and B (ID consistency), MDSC [36] (no public code: choices documented).
#pragma once

#include <torch/types.h>

#include <array>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace ude2::metrics {

// ---------------------------------------------------------------------------------------------------------
// Distribution metrics (Tables 1-3: FID, Div, MM)

// Mean [D] and covariance [D, D] (unbiased, N - 1, as numpy.cov) of features [N, D], N >= 2; double. The
// covariance is exactly symmetric; float32 features are read in place (no float64 copy of them is made).
struct GaussianStats {
  torch::Tensor mu;     // [D]
  torch::Tensor sigma;  // [D, D]
};
GaussianStats gaussian_stats(const torch::Tensor& features);

// Frechet distance between two Gaussians (Heusel et al. 2017; the FID of T2M/HumanML3D):
//   FID = |mu1 - mu2|^2 + Tr(S1 + S2 - 2 (S1 S2)^{1/2}).
// Tr (S1 S2)^{1/2} is computed stably as sum_i sqrt(lambda_i) of a symmetric PSD matrix M with the eigenvalues
// of S1 S2: M = L^T S2 L with the Cholesky factor S1 = L L^T when S1 is positive definite, else
// M = S1^{1/2} S2 S1^{1/2} with S1^{1/2} from a symmetric eigen-decomposition; the lambda_i from a symmetric
// eigenvalue solver. Eigenvalues below 0 (round-off) are clamped to 0, and so is a final value below 0.
// Units: squared feature units.
double frechet_distance(const GaussianStats& a, const GaussianStats& b);
// FID between feature sets a [N, D] and b [M, D] (N, M >= 2).
double fid(const torch::Tensor& a, const torch::Tensor& b);
// Square root of a symmetric positive semi-definite matrix [D, D] by eigh (negative eigenvalues -> 0).
torch::Tensor sqrtm_psd(const torch::Tensor& s);

// Diversity (T2M): `pairs` first indices and `pairs` second indices, each drawn uniformly without replacement
// from the N samples; Div = mean_k |x[i_k] - x[j_k]|. Needs N >= pairs. Units: feature units.
// The two lists are drawn independently (as T2M does), so i_k == j_k may happen and counts 0.
double diversity(const torch::Tensor& features, int64_t pairs = 300, uint64_t seed = 0);

// MultiModality (T2M): features [C, G, D], G generations for each of C conditions; for each condition the
// same `pairs` first and second indices (drawn without replacement from G, G >= pairs) are compared:
// MM = mean over conditions and pairs of |x[c, i_k] - x[c, j_k]|. The paper uses G = 30, pairs = 10.
double multimodality(const torch::Tensor& features, int64_t pairs = 10, uint64_t seed = 0);
// The same with features [N, D] grouped by condition labels [N]: each group draws its own indices from its
// members (each group needs >= pairs members); MM = mean over all drawn pairs of all groups.
double multimodality_grouped(const torch::Tensor& features, const torch::Tensor& labels, int64_t pairs = 10,
                             uint64_t seed = 0);

// ---------------------------------------------------------------------------------------------------------
// Text-motion alignment (Table 1 R-precision and matching score, Table 6)

struct RPrecision {
  std::array<double, 5> top{};  // top[k-1]: fraction of samples whose true partner ranks within the k nearest
  double matching_score = 0;    // mean Euclidean distance of the true pairs (feature units)
  int64_t samples = 0;          // samples used (whole batches only)
};
// R-precision (T2M protocol): pairs (text[i], motion[i]) of [N, D] embeddings are shuffled with `seed`
// (no shuffle when seed is kNoShuffle) and cut into batches of `batch` (the last partial batch is dropped,
// as the reference loader does; N >= batch); within a batch each text ranks the batch's motions by Euclidean
// distance (1 true + batch-1 others). Ties count against the true partner (rank = number of others at a
// distance <= the true one), so constant embeddings score 0, not 1. Chance level for top-k is k / batch.
inline constexpr uint64_t kNoShuffle = ~uint64_t{0};
RPrecision r_precision(const torch::Tensor& text, const torch::Tensor& motion, int64_t batch = 32,
                       uint64_t seed = kNoShuffle);

// ---------------------------------------------------------------------------------------------------------
// Music-dance beat alignment (Table 2 BAS, Bailando)

// Mean joint speed of joints [T, J, 3]: v[t] = mean_j |x[t+1, j] - x[t, j]|, t = 0..T-2 (units / frame).
torch::Tensor mean_joint_speed(const torch::Tensor& joints);
// 1-D Gaussian smoothing as scipy.ndimage.gaussian_filter1d(x, sigma) with its defaults: kernel radius
// int(4 sigma + 0.5), boundary mode 'reflect' (d c b a | a b c d | d c b a). x [T] -> [T], double.
torch::Tensor gaussian_smooth(const torch::Tensor& x, double sigma);
// Strict local minima x[t] < x[t-1] and x[t] < x[t+1], 0 < t < T-1 (scipy argrelextrema(np.less)).
std::vector<int64_t> local_minima(const torch::Tensor& x);
// Motion beats of joints [T, J, 3]: local minima of the smoothed mean joint speed (sigma in frames, 5 in
// Bailando). Index t is the speed between frames t and t+1, used as a frame index as Bailando does.
std::vector<int64_t> motion_beats(const torch::Tensor& joints, double sigma = 5);
// BAS of one clip: mean over music beats b of exp(-min_m (m - b)^2 / (2 sigma^2)), sigma = 3 frames
// (Bailando). Beats are frame indices. No music beats: UserError; no motion beats: 0.
double beat_align_score(const std::vector<int64_t>& motion_beats, const std::vector<int64_t>& music_beats,
                        double sigma = 3);
// BAS of joints [T, J, 3] against music beats (frame indices).
double bas(const torch::Tensor& joints, const std::vector<int64_t>& music_beats);
// Dataset BAS: the mean over clips of each clip's BAS (joints[i] [T_i, J, 3], music_beats[i]). Every clip is
// checked before any is scored; clips are scored on LibTorch's threads and summed in order.
double bas_mean(const std::vector<torch::Tensor>& joints, const std::vector<std::vector<int64_t>>& music_beats);

// ---------------------------------------------------------------------------------------------------------
// Style and identity consistency (Table 2 MDSC, Table 3 ID consistency)

// Classification accuracy: fraction of rows with argmax(logits [N, C]) == labels [N] (first maximum wins).
// MDSC Acc (genre of a dance) and ID Acc (speaker of a motion).
double accuracy(const torch::Tensor& logits, const torch::Tensor& labels);
// Accuracy of nearest-centre classification: embeddings [N, D] get the label of the nearest of
// centres [C, D] (Euclidean), compared with labels [N]. ID Acc when only learned cluster centres are given.
double nearest_centre_accuracy(const torch::Tensor& embeddings, const torch::Tensor& centres,
                               const torch::Tensor& labels);

enum class Similarity { cosine, euclidean };
// MDSC Top-1 Retr.: music [N, D] queries rank all N dances [N, D]; the fraction whose top-1 is its own dance.
// Choice (no public code): over the whole set, not batches, with cosine similarity by default (the space Simi
// is measured in); Euclidean ranks by smallest distance. Ties count against the true partner.
double retrieval_top1(const torch::Tensor& music, const torch::Tensor& dance, Similarity sim = Similarity::cosine);

// I2I (Appendix B, used for MDSC too): for sample n with label y_n and centres c_0..c_{C-1},
//   d_intra(n) = |z_n - c_{y_n}|,   d_inter(n) = 1/(C-1) sum_{j != y_n} |z_n - c_j|,
//   I2I = mean_n d_intra(n) / mean_n d_inter(n)   (a ratio of means; lower is better, unitless).
// `centres` [C, D] are the learned cluster centres (ID consistency); undefined: the mean embedding of each
// label present (MDSC, whose genre clusters have no stored centres), C = number of distinct labels. C >= 2.
double i2i(const torch::Tensor& embeddings, const torch::Tensor& labels, const torch::Tensor& centres = {});

// MDSC Simi: mean cosine similarity of paired rows a[i], b[i] ([N, D] each; a zero row counts as 0).
double mean_pair_cosine(const torch::Tensor& a, const torch::Tensor& b);

// ---------------------------------------------------------------------------------------------------------
// Codebook usage (Fig. 12, the re-initialisation ablation)

// How often each of K codes occurs in ids (any shape, integers in [0, K)); [K] double.
torch::Tensor code_counts(const torch::Tensor& ids, int64_t codebook_size);
struct CodeUsage {
  double activation_rate = 0;  // fraction of the K codes used at least once
  double perplexity = 0;       // exp(-sum_k p_k ln p_k), p = counts / sum; in [1, K]; 0 when nothing was used
  int64_t active = 0;          // codes used at least once
};
// Usage statistics of counts [K] (>= 0).
CodeUsage code_usage(const torch::Tensor& counts);

// ---------------------------------------------------------------------------------------------------------
// Reconstruction errors (Table 4)

struct JointErrors {
  double mpjpe = 0, mpjve = 0, mpjae = 0;           // per-joint Euclidean norms (below)
  double mpjpe_l1 = 0, mpjve_l1 = 0, mpjae_l1 = 0;  // the official code's F.l1_loss of the same errors: the mean
                                                    // absolute coordinate, |d| averaged over (b, t, j, xyz); the
                                                    // paper's Table 4 figures (0.054 / 0.087 / 0.018) are these
};
// pred, gt [B, T, J, 3] (or [T, J, 3]) joint positions in metres, predictions already re-anchored to the GT
// first-frame root by the caller. With d = pred - gt:
//   MPJPE = mean over valid (b, t, j) of |d[b,t,j]|                          (metres)
//   MPJVE = mean over valid (b, t, j) of |d[b,t+1,j] - d[b,t,j]|             (metres / frame)
//   MPJAE = mean over valid (b, t, j) of |d[b,t+2,j] - 2 d[b,t+1,j] + d[b,t,j]| (metres / frame^2)
// and the *_l1 forms: the same three with |.| the mean of the 3 absolute components instead of the norm
// (modules/vqvae/evaluator.py of the official code: F.l1_loss of joints, velocities, accelerations).
// i.e. the errors of the first and second differences along T. mask [B, T] (or [T]) bool: a frame is valid
// when true; a difference is valid when all the frames it uses are. No valid entry: that error is 0. Errors of
// frames outside the mask are not summed at all (a NaN there does not reach the result). Clips are summed in
// order, split over LibTorch's threads: the same result on any thread count.
JointErrors joint_errors(const torch::Tensor& pred, const torch::Tensor& gt, const torch::Tensor& mask = {});

// Streaming version over many batches: mean() equals joint_errors on all the batches concatenated along B.
class JointErrorAccumulator {
 public:
  void add(const torch::Tensor& pred, const torch::Tensor& gt, const torch::Tensor& mask = {});
  JointErrors mean() const;
  int64_t positions() const { return n_[0]; }  // valid (b, t, j) counted for MPJPE so far

 private:
  std::array<double, 3> sum_{};
  std::array<double, 3> l1_{};
  std::array<int64_t, 3> n_{};
};

// ---------------------------------------------------------------------------------------------------------
// Repetitions (every figure of Tables 1-3 is repeated 20 times)

struct Repeated {
  double mean = 0;             // mean of the values
  double ci95 = 0;             // 1.96 sd / sqrt(R), sd the population standard deviation (ddof 0, as T2M)
  std::vector<double> values;  // one per repetition
};
// Summary of given values (at least one).
Repeated summarize(const std::vector<double>& values);
// Run `figure(seed + r)` for r = 0..repeats-1 (repeats >= 1).
Repeated repeat(const std::function<double(uint64_t seed)>& figure, int repeats = 20, uint64_t seed = 0);
// The same for a figure with several values (all calls must return the same count).
std::vector<Repeated> repeat_many(const std::function<std::vector<double>(uint64_t seed)>& figure, int repeats = 20,
                                  uint64_t seed = 0);
// "54.48 ± 0.21": the mean and ci95 with `decimals` decimals (scale multiplies both, e.g. 100 for percent).
std::string format_ci(const Repeated& r, int decimals = 2, double scale = 1);

}  // namespace ude2::metrics
