#include "motion/rotations.h"

#include <array>

#include "core/error.h"

namespace ude2 {

namespace {

torch::Tensor normalized(const torch::Tensor& v) {
  return v / v.norm(2, -1, true).clamp_min(1e-12);
}

// Element (r, c) of a [..., 3, 3] batch.
torch::Tensor at(const torch::Tensor& m, int64_t r, int64_t c) { return m.select(-2, r).select(-1, c); }

// 9 tensors [...] in row-major order -> [..., 3, 3].
torch::Tensor matrix_of(const std::array<torch::Tensor, 9>& e) {
  auto flat = torch::stack({e[0], e[1], e[2], e[3], e[4], e[5], e[6], e[7], e[8]}, -1);
  auto sizes = flat.sizes().vec();
  sizes.pop_back();
  sizes.push_back(3);
  sizes.push_back(3);
  return flat.view(sizes);
}

// Rotation by `angle` [...] about one coordinate axis (0 = x, 1 = y, 2 = z), [..., 3, 3].
torch::Tensor elementary(int axis, const torch::Tensor& angle) {
  auto c = angle.cos();
  auto s = angle.sin();
  auto one = torch::ones_like(angle);
  auto zero = torch::zeros_like(angle);
  if (axis == 0) return matrix_of({one, zero, zero, zero, c, -s, zero, s, c});
  if (axis == 1) return matrix_of({c, zero, s, zero, one, zero, -s, zero, c});
  return matrix_of({c, -s, zero, s, c, zero, zero, zero, one});
}

std::array<int, 3> parse_order(const std::string& order) {
  std::array<int, 3> axes{};
  bool ok = order.size() == 3;
  for (size_t i = 0; ok && i < 3; ++i) {
    const char ch = order[i];
    if (ch == 'X' || ch == 'x') axes[i] = 0;
    else if (ch == 'Y' || ch == 'y') axes[i] = 1;
    else if (ch == 'Z' || ch == 'z') axes[i] = 2;
    else ok = false;
  }
  ok = ok && axes[0] != axes[1] && axes[1] != axes[2] && axes[0] != axes[2];
  if (!ok) {
    throw UserError("rotation order " + quote(order) + ": expected three distinct letters of XYZ, e.g. 'ZXY'");
  }
  return axes;
}

}  // namespace

torch::Tensor axis_angle_to_matrix(const torch::Tensor& axis_angle) {
  TORCH_CHECK(axis_angle.size(-1) == 3, "axis_angle_to_matrix: expected [..., 3], got ", axis_angle.sizes());
  const auto& v = axis_angle;
  auto theta2 = (v * v).sum(-1, true);  // [..., 1]
  auto theta = theta2.sqrt();
  // Below 1e-3 rad the Taylor series are exact to double precision and avoid 0/0.
  auto small = theta < 1e-3;
  auto safe = torch::where(small, torch::ones_like(theta), theta);
  auto half_sin = (safe * 0.5).sin() / safe;
  auto a = torch::where(small, 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0, safe.sin() / safe);
  // (1 - cos t) / t^2 written as 2 sin^2(t/2) / t^2: no cancellation for small t.
  auto b = torch::where(small, 0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0, 2.0 * half_sin * half_sin);
  auto x = v.select(-1, 0), y = v.select(-1, 1), z = v.select(-1, 2);
  auto zero = torch::zeros_like(x);
  auto k = matrix_of({zero, -z, y, z, zero, -x, -y, x, zero});
  // R = I + a K + b K^2 with K^2 = v v^T - |v|^2 I.
  auto eye = torch::eye(3, v.options());
  auto outer = v.unsqueeze(-1) * v.unsqueeze(-2);
  auto a3 = a.unsqueeze(-1), b3 = b.unsqueeze(-1), t3 = theta2.unsqueeze(-1);
  return eye * (1.0 - b3 * t3) + a3 * k + b3 * outer;
}

torch::Tensor axis_angle_to_quaternion(const torch::Tensor& axis_angle) {
  TORCH_CHECK(axis_angle.size(-1) == 3, "axis_angle_to_quaternion: expected [..., 3], got ", axis_angle.sizes());
  auto theta2 = (axis_angle * axis_angle).sum(-1, true);
  auto theta = theta2.sqrt();
  auto small = theta < 1e-3;
  auto safe = torch::where(small, torch::ones_like(theta), theta);
  auto s = torch::where(small, 0.5 - theta2 / 48.0 + theta2 * theta2 / 3840.0, (safe * 0.5).sin() / safe);
  return torch::cat({(theta * 0.5).cos(), axis_angle * s}, -1);
}

torch::Tensor quaternion_to_axis_angle(const torch::Tensor& quaternion) {
  TORCH_CHECK(quaternion.size(-1) == 4, "quaternion_to_axis_angle: expected [..., 4], got ", quaternion.sizes());
  auto q = normalized(quaternion);
  q = torch::where(q.narrow(-1, 0, 1) < 0, -q, q);  // w >= 0: angle in [0, pi]
  auto w = q.narrow(-1, 0, 1);
  auto xyz = q.narrow(-1, 1, 3);
  auto n = xyz.norm(2, -1, true);
  auto small = n < 1e-4;
  auto safe_n = torch::where(small, torch::ones_like(n), n);
  // angle / n = 2 atan2(n, w) / n; for small n (w ~ 1) its series 2/w (1 - n^2 / (3 w^2)).
  auto w_safe = torch::where(small, w, torch::ones_like(w));
  auto series = 2.0 / w_safe * (1.0 - n * n / (3.0 * w_safe * w_safe));
  auto factor = torch::where(small, series, 2.0 * torch::atan2(n, w) / safe_n);
  return xyz * factor;
}

torch::Tensor quaternion_to_matrix(const torch::Tensor& quaternion) {
  TORCH_CHECK(quaternion.size(-1) == 4, "quaternion_to_matrix: expected [..., 4], got ", quaternion.sizes());
  auto q = normalized(quaternion);
  auto w = q.select(-1, 0), x = q.select(-1, 1), y = q.select(-1, 2), z = q.select(-1, 3);
  return matrix_of({1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                    2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                    2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)});
}

torch::Tensor matrix_to_quaternion(const torch::Tensor& matrix) {
  TORCH_CHECK(matrix.dim() >= 2 && matrix.size(-1) == 3 && matrix.size(-2) == 3,
              "matrix_to_quaternion: expected [..., 3, 3], got ", matrix.sizes());
  auto m00 = at(matrix, 0, 0), m01 = at(matrix, 0, 1), m02 = at(matrix, 0, 2);
  auto m10 = at(matrix, 1, 0), m11 = at(matrix, 1, 1), m12 = at(matrix, 1, 2);
  auto m20 = at(matrix, 2, 0), m21 = at(matrix, 2, 1), m22 = at(matrix, 2, 2);
  // t_i = 4 q_i^2 for the component the candidate divides by; the largest t_i is >= 1, so its candidate is
  // well conditioned (near pi the w-based formula alone would divide by ~0).
  auto t0 = 1 + m00 + m11 + m22, t1 = 1 + m00 - m11 - m22, t2 = 1 - m00 + m11 - m22, t3 = 1 - m00 - m11 + m22;
  auto c0 = torch::stack({t0, m21 - m12, m02 - m20, m10 - m01}, -1);
  auto c1 = torch::stack({m21 - m12, t1, m01 + m10, m02 + m20}, -1);
  auto c2 = torch::stack({m02 - m20, m01 + m10, t2, m12 + m21}, -1);
  auto c3 = torch::stack({m10 - m01, m02 + m20, m12 + m21, t3}, -1);
  auto t = torch::stack({t0, t1, t2, t3}, -1);                                      // [..., 4]
  auto cands = torch::stack({c0, c1, c2, c3}, -2) / (2 * t.clamp_min(0.1).sqrt()).unsqueeze(-1);  // [..., 4, 4]
  auto best = t.argmax(-1, true).unsqueeze(-1);                                     // [..., 1, 1]
  auto sizes = cands.sizes().vec();
  sizes[sizes.size() - 2] = 1;
  auto q = cands.gather(-2, best.expand(sizes)).squeeze(-2);
  q = normalized(q);
  return torch::where(q.narrow(-1, 0, 1) < 0, -q, q);
}

torch::Tensor matrix_to_axis_angle(const torch::Tensor& matrix) {
  return quaternion_to_axis_angle(matrix_to_quaternion(matrix));
}

torch::Tensor quaternion_multiply(const torch::Tensor& a, const torch::Tensor& b) {
  auto aw = a.select(-1, 0), ax = a.select(-1, 1), ay = a.select(-1, 2), az = a.select(-1, 3);
  auto bw = b.select(-1, 0), bx = b.select(-1, 1), by = b.select(-1, 2), bz = b.select(-1, 3);
  return torch::stack({aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                       aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw},
                      -1);
}

torch::Tensor matrix_to_rot6d(const torch::Tensor& matrix) {
  return torch::cat({matrix.select(-1, 0), matrix.select(-1, 1)}, -1);
}

torch::Tensor rot6d_to_matrix(const torch::Tensor& rot6d) {
  TORCH_CHECK(rot6d.size(-1) == 6, "rot6d_to_matrix: expected [..., 6], got ", rot6d.sizes());
  auto b1 = normalized(rot6d.narrow(-1, 0, 3));
  auto a2 = rot6d.narrow(-1, 3, 3);
  auto b2 = normalized(a2 - (b1 * a2).sum(-1, true) * b1);
  auto b3 = torch::cross(b1, b2, -1);
  return torch::stack({b1, b2, b3}, -1);
}

torch::Tensor matmul3(const torch::Tensor& a, const torch::Tensor& b) {
  // (a @ b)[i, k] = sum_j a[i, j] b[j, k] as three broadcast outer products: elementwise kernels only (a
  // reduction over a middle dim of a 5-D broadcast is several times slower).
  auto c = a.narrow(-1, 0, 1) * b.narrow(-2, 0, 1);
  c = c + a.narrow(-1, 1, 1) * b.narrow(-2, 1, 1);
  return c + a.narrow(-1, 2, 1) * b.narrow(-2, 2, 1);
}

torch::Tensor matvec3(const torch::Tensor& m, const torch::Tensor& v) {
  // m v = sum_j m[:, j] v[j]
  auto c = m.select(-1, 0) * v.narrow(-1, 0, 1);
  c = c + m.select(-1, 1) * v.narrow(-1, 1, 1);
  return c + m.select(-1, 2) * v.narrow(-1, 2, 1);
}

torch::Tensor euler_to_matrix(const torch::Tensor& angles, const std::string& order) {
  const auto axes = parse_order(order);
  TORCH_CHECK(angles.size(-1) == 3, "euler_to_matrix: expected [..., 3], got ", angles.sizes());
  auto r = elementary(axes[0], angles.select(-1, 0));
  r = matmul3(r, elementary(axes[1], angles.select(-1, 1)));
  return matmul3(r, elementary(axes[2], angles.select(-1, 2)));
}

torch::Tensor matrix_to_euler(const torch::Tensor& matrix, const std::string& order) {
  const auto axes = parse_order(order);
  const int i = axes[0], j = axes[1], k = axes[2];
  // s = +1 for the cyclic orders (XYZ, YZX, ZXY), -1 for the others; the formulas below are those of XYZ
  // with the signs of the off-diagonal terms following the permutation's parity.
  const double s = ((j - i + 3) % 3 == 1) ? 1.0 : -1.0;
  auto rii = at(matrix, i, i), rij = at(matrix, i, j), rik = at(matrix, i, k);
  auto rjk = at(matrix, j, k), rkk = at(matrix, k, k), rkj = at(matrix, k, j), rjj = at(matrix, j, j);
  auto cb = (rii * rii + rij * rij).sqrt();
  auto b = torch::atan2(s * rik, cb);
  const double eps = matrix.scalar_type() == torch::kDouble ? 1e-9 : 1e-5;
  auto lock = cb < eps;
  // At gimbal lock only a + c (or a - c) is defined: put it all in a and set c = 0.
  auto a = torch::where(lock, torch::atan2(s * rkj, rjj), torch::atan2(-s * rjk, rkk));
  auto c = torch::where(lock, torch::zeros_like(cb), torch::atan2(-s * rij, rii));
  return torch::stack({a, b, c}, -1);
}

torch::Tensor quaternion_slerp(const torch::Tensor& q0, const torch::Tensor& q1, const torch::Tensor& t) {
  auto d = (q0 * q1).sum(-1, true);
  auto q1s = torch::where(d < 0, -q1, q1);  // shorter arc
  d = d.abs().clamp_max(1.0);
  auto tt = t.to(q0.scalar_type()).unsqueeze(-1);
  auto theta = d.acos();
  auto sin_theta = theta.sin();
  auto near = sin_theta < 1e-6;
  auto safe = torch::where(near, torch::ones_like(sin_theta), sin_theta);
  auto w0 = torch::where(near, 1.0 - tt, ((1.0 - tt) * theta).sin() / safe);
  auto w1 = torch::where(near, tt, (tt * theta).sin() / safe);
  return normalized(w0 * q0 + w1 * q1s);
}

}  // namespace ude2
