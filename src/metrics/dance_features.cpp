#include "metrics/dance_features.h"

#include <cmath>
#include <map>
#include <string>

#include <torch/torch.h>

#include "core/error.h"
#include "metrics/metrics.h"

namespace ude2::metrics {

namespace {

void check_positions(const torch::Tensor& p, const char* what) {
  if (p.dim() != 3 || p.size(1) != 24 || p.size(2) != 3 || p.size(0) < 2)
    throw UserError(std::string(what) + ": positions of shape " + c10::str(p.sizes()) +
                    ", expected [T >= 2, 24, 3] (SMPL's 24 joints)");
}

// Rows k of x [N, ...] (clamped), zero where `valid` [N] is false: one term of a window sum.
torch::Tensor masked_rows(const torch::Tensor& x, const torch::Tensor& k, const torch::Tensor& valid) {
  const auto rows = x.index_select(0, k.clamp(0, x.size(0) - 1));
  std::vector<int64_t> shape(static_cast<size_t>(x.dim()), 1);
  shape[0] = valid.size(0);
  return rows * valid.to(x.scalar_type()).view(shape);
}

}  // namespace

torch::Tensor bailando_positions(const torch::Tensor& joints, int64_t max_frames) {
  check_positions(joints, "Bailando features");
  const auto p = joints.narrow(0, 0, std::min(max_frames, joints.size(0))).to(torch::kDouble);
  return p - p[0][0];
}

torch::Tensor bailando_kinetic_features(const torch::Tensor& positions) {
  check_positions(positions, "Bailando kinetic features");
  const auto p = positions.to(torch::kDouble);
  const int64_t t = p.size(0);
  const double dt = 1.0 / 60.0;
  // d[k] = p[k] - p[k - 1] (k >= 1, d[0] unused); a[k] = ((p[k+1] - p[k]) / dt - (p[k] - p[k-1] / dt)) / dt.
  auto d = torch::zeros_like(p);
  d.narrow(0, 1, t - 1).copy_(p.narrow(0, 1, t - 1) - p.narrow(0, 0, t - 1));
  auto a = torch::zeros_like(p);
  if (t >= 3)
    a.narrow(0, 1, t - 2)
        .copy_(((p.narrow(0, 2, t - 2) - p.narrow(0, 1, t - 2)) / dt -
                (p.narrow(0, 1, t - 2) - p.narrow(0, 0, t - 2) / dt)) /
               dt);
  const auto i = torch::arange(1, t, torch::kLong);  // frames 1 .. T-1
  auto vel = torch::zeros({t - 1, 24, 3}, torch::kDouble), acc = torch::zeros_like(vel);
  auto vel_n = torch::zeros({t - 1}, torch::kDouble), acc_n = torch::zeros_like(vel_n);
  for (int64_t j = -2; j <= 2; ++j) {  // the window, added in Bailando's order
    const auto k = i + j;
    const auto v_ok = (k >= 1).logical_and(k < t), a_ok = (k >= 1).logical_and(k + 1 < t);
    vel = vel + masked_rows(d, k, v_ok);
    acc = acc + masked_rows(a, k, a_ok);
    vel_n = vel_n + v_ok.to(torch::kDouble);
    acc_n = acc_n + a_ok.to(torch::kDouble);
  }
  const auto v = vel / (vel_n * dt).view({-1, 1, 1});
  const auto horizontal = v.select(2, 0).pow(2) + v.select(2, 2).pow(2);  // squared norm of (x, z)
  const auto vertical = v.select(2, 1).pow(2);
  const auto energy = (acc / acc_n.view({-1, 1, 1})).norm(2, 2);  // 0 / 0 (no whole window) is NaN, as there
  const double n = static_cast<double>(t - 1);
  return torch::stack({horizontal.sum(0) / n, vertical.sum(0) / n, energy.sum(0) / n}, 1)
      .reshape({72})
      .to(torch::kFloat);
}

torch::Tensor bailando_manual_features(const torch::Tensor& positions) {
  check_positions(positions, "Bailando geometric features");
  static const std::map<std::string, int64_t> index = {
      {"root", 0},    {"lhip", 1},         {"rhip", 2},         {"belly", 3},   {"lknee", 4},      {"rknee", 5},
      {"spine", 6},   {"lankle", 7},       {"rankle", 8},       {"chest", 9},   {"ltoes", 10},     {"rtoes", 11},
      {"neck", 12},   {"linshoulder", 13}, {"rinshoulder", 14}, {"head", 15},   {"lshoulder", 16}, {"rshoulder", 17},
      {"lelbow", 18}, {"relbow", 19},      {"lwrist", 20},      {"rwrist", 21}, {"lhand", 22},     {"rhand", 23}};
  const auto p = positions.to(torch::kDouble);
  const int64_t t = p.size(0), f = t - 1;
  const auto cur = p.narrow(0, 1, f), prev = p.narrow(0, 0, f);
  const auto y_min = cur.select(2, 1).amin(1);
  const auto point = [&](const std::string& j) -> torch::Tensor {  // [F, 3]
    if (j == "zero") return torch::zeros({f, 3}, torch::kDouble);
    if (j == "y_unit") return torch::tensor({0.0, 1.0, 0.0}, torch::kDouble).expand({f, 3});
    if (j == "minus_y_unit") return torch::tensor({0.0, -1.0, 0.0}, torch::kDouble).expand({f, 3});
    if (j == "y_min")
      return torch::stack({torch::zeros({f}, torch::kDouble), y_min, torch::zeros({f}, torch::kDouble)}, 1);
    return cur.select(1, index.at(j));
  };
  const auto before = [&](const std::string& j) { return prev.select(1, index.at(j)); };
  const auto dot = [](const torch::Tensor& x, const torch::Tensor& y) { return (x * y).sum(1); };
  const auto norm = [](const torch::Tensor& x) { return x.norm(2, 1); };
  const double per_second = 120.0;  // the helpers' time_per_frame, 1/120 s
  const auto dist = [](std::vector<double> x, std::vector<double> y) {
    return std::sqrt((x[0] - y[0]) * (x[0] - y[0]) + (x[1] - y[1]) * (x[1] - y[1]) + (x[2] - y[2]) * (x[2] - y[2]));
  };
  const double hl =
      dist({1.99113488e-01, 2.36807942e-01, -1.80702247e-02}, {4.54445392e-01, 2.21158922e-01, -4.10167128e-02});
  const double sw =
      dist({1.99113488e-01, 2.36807942e-01, -1.80702247e-02}, {-1.91692337e-01, 2.36928746e-01, -1.23055102e-02});
  const double hw =
      dist({5.64076714e-02, -3.23069185e-01, 1.09197125e-02}, {-6.24834076e-02, -3.31302464e-01, 1.50412619e-02});
  // The relations (utils/features/utils.py): each [F] bool.
  const auto move = [&](const char* j1, const char* j2, const char* j3, double thr) {
    const auto v = (point(j3) - point(j1)) - (before(j3) - before(j1));
    const auto dir = point(j2) - point(j1);
    return dot(v, dir) / norm(dir) * per_second > thr;
  };
  const auto nmove = [&](const char* j1, const char* j2, const char* j3, const char* j4, double thr) {
    const auto v = (point(j4) - point(j1)) - (before(j4) - before(j1));
    const auto dir = torch::cross(point(j3) - point(j1), point(j2) - point(j1), 1);
    return dot(v, dir) / norm(dir) * per_second > thr;
  };
  const auto plane = [&](const char* a, const char* b, const char* c, const char* q, double thr) {
    const auto n = torch::cross(point(c) - point(a), point(b) - point(a), 1);
    return dot(n, point(q) - point(a)) / norm(n) > thr;
  };
  const auto nplane = [&](const char* n1, const char* n2, const char* a, const char* q, double thr) {
    const auto n = point(n2) - point(n1);
    return dot(n, point(q) - point(a)) / norm(n) > thr;
  };
  const auto angle = [&](const char* j1, const char* j2, const char* k1, const char* k2, double lo, double hi) {
    const auto j = point(j2) - point(j1), k = point(k2) - point(k1);
    const auto deg = torch::acos(dot(j, k) / (norm(j) * norm(k))) * (180.0 / M_PI);
    return (deg > lo).logical_and(deg < hi);
  };
  const auto fast = [&](const char* j, double thr) { return norm(point(j) - before(j)) * per_second > thr; };
  const std::vector<torch::Tensor> r = {nmove("neck", "rhip", "lhip", "rwrist", 1.8 * hl),
                                        nmove("neck", "lhip", "rhip", "lwrist", 1.8 * hl),
                                        nplane("chest", "neck", "neck", "rwrist", 0.2 * hl),
                                        nplane("chest", "neck", "neck", "lwrist", 0.2 * hl),
                                        move("belly", "chest", "chest", 1.8 * hl),
                                        move("belly", "chest", "chest", 1.8 * hl),
                                        angle("relbow", "rshoulder", "relbow", "rwrist", 0, 110),
                                        angle("lelbow", "lshoulder", "lelbow", "lwrist", 0, 110),
                                        nplane("lshoulder", "rshoulder", "lwrist", "rwrist", 2.5 * sw),
                                        move("lwrist", "rwrist", "rwrist", 1.4 * hl),
                                        move("rwrist", "root", "lwrist", 1.4 * hl),
                                        move("lwrist", "root", "rwrist", 1.4 * hl),
                                        fast("rwrist", 2.5 * hl),
                                        fast("lwrist", 2.5 * hl),
                                        plane("root", "lhip", "ltoes", "rankle", 0.38 * hl),
                                        plane("root", "rhip", "rtoes", "lankle", 0.38 * hl),
                                        nplane("zero", "y_unit", "y_min", "rankle", 1.2 * hl),
                                        nplane("zero", "y_unit", "y_min", "lankle", 1.2 * hl),
                                        nplane("lhip", "rhip", "lankle", "rankle", 2.1 * hw),
                                        angle("rknee", "rhip", "rknee", "rankle", 0, 110),
                                        angle("lknee", "lhip", "lknee", "lankle", 0, 110),
                                        fast("rankle", 2.5 * hl),
                                        fast("lankle", 2.5 * hl),
                                        angle("neck", "root", "rshoulder", "relbow", 25, 180),
                                        angle("neck", "root", "lshoulder", "lelbow", 25, 180),
                                        angle("neck", "root", "rhip", "rknee", 50, 180),
                                        angle("neck", "root", "lhip", "lknee", 50, 180),
                                        plane("rankle", "neck", "lankle", "root", 0.5 * hl),
                                        angle("neck", "root", "zero", "y_unit", 70, 110),
                                        nplane("zero", "minus_y_unit", "y_min", "rwrist", -1.2 * hl),
                                        nplane("zero", "minus_y_unit", "y_min", "lwrist", -1.2 * hl),
                                        fast("root", 2.3 * hl)};
  return torch::stack(r, 1).to(torch::kFloat).mean(0);
}

int64_t constant_columns(const torch::Tensor& features) {
  if (features.size(0) < 2) return features.size(1);
  return (features.to(torch::kDouble).std(0, /*unbiased=*/false) == 0).sum().item<int64_t>();
}

double mean_pairwise_distance(const torch::Tensor& features) {
  if (features.dim() != 2 || features.size(0) < 2)
    throw UserError("mean pairwise distance: features of shape " + c10::str(features.sizes()) +
                    ", expected [N >= 2, D]");
  const auto x = features.to(torch::kDouble);
  const int64_t n = x.size(0);
  const auto d = torch::cdist(x, x);
  return torch::triu(d, 1).sum().item<double>() / (static_cast<double>(n * n - n) / 2.0);
}

DanceQuality bailando_quality(const torch::Tensor& gt_kinetic, const torch::Tensor& gt_manual,
                              const torch::Tensor& kinetic, const torch::Tensor& manual) {
  const auto normalise = [](const torch::Tensor& gt, const torch::Tensor& x) {
    const auto g = gt.to(torch::kDouble);
    const auto mean = g.mean(0), std = g.std(0, /*unbiased=*/false) + 1e-10;
    return std::make_pair((g - mean) / std, (x.to(torch::kDouble) - mean) / std);
  };
  const auto [gk, pk] = normalise(gt_kinetic, kinetic);
  const auto [gm, pm] = normalise(gt_manual, manual);
  DanceQuality q;
  q.fid_k = fid(pk, gk);
  q.fid_g = fid(pm, gm);
  q.div_k = mean_pairwise_distance(pk);
  q.div_g = mean_pairwise_distance(pm);
  q.div_k_gt = mean_pairwise_distance(gk);
  q.div_g_gt = mean_pairwise_distance(gm);
  return q;
}

}  // namespace ude2::metrics
