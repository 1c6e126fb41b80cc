#include "motion/rotations.h"

#include <ATen/Dispatch.h>
#include <torch/torch.h>

#include <array>
#include <cmath>

#include "core/error.h"
#include "core/parallel.h"

namespace ude2 {

namespace {

torch::Tensor normalized(const torch::Tensor& v) { return v / v.norm(2, -1, true).clamp_min(1e-12); }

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

// Rotations per parallel task: each costs tens of nanoseconds, so small batches stay on one thread.
constexpr int64_t kPlainGrain = 16384;

// out[..., out_width] = f(in[..., in_width]) row by row, as loops over the values, in the input's dtype.
template <typename F>
torch::Tensor plain_map(const torch::Tensor& in, int64_t in_width, std::vector<int64_t> out_tail, F f) {
  const auto x = in.contiguous();
  auto sizes = x.sizes().vec();
  sizes.resize(sizes.size() - (in_width == 9 ? 2 : 1));
  const int64_t rows = c10::multiply_integers(sizes);
  int64_t out_width = 1;
  for (auto d : out_tail) out_width *= d;
  sizes.insert(sizes.end(), out_tail.begin(), out_tail.end());
  auto out = torch::empty(sizes, x.options());
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "plain_rotations", [&] {
    const scalar_t* src = x.data_ptr<scalar_t>();
    scalar_t* dst = out.data_ptr<scalar_t>();
    parallel::chunks(rows, kPlainGrain, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) f(src + i * in_width, dst + i * out_width);
    });
  });
  return out;
}

}  // namespace

bool plain_rotations(const torch::Tensor& t) {
  return t.defined() && t.device().is_cpu() &&
         (t.scalar_type() == torch::kFloat || t.scalar_type() == torch::kDouble) &&
         !(t.requires_grad() && torch::GradMode::is_enabled());
}

std::array<int, 3> euler_axes(const std::string& order) { return parse_order(order); }

namespace {

// The [plain] conversions run as loops on every plain tensor, float32 included. The loops' std::sin and the tensor
// ops' vectorised sin differ in the last bit of float32; the synthetic world, whose float32 joint positions define
// the data every training run and test sees, keeps the tensor form (axis_angle_to_matrix_tensor_ops) so that it
// stays bit for bit what it was.
bool plain_conversion(const torch::Tensor& t) { return plain_rotations(t); }

}  // namespace

namespace rot3 {

// Each kernel follows its tensor function line by line (same terms, same order of operations), so the two
// agree to the rounding of the elementwise kernels.

template <typename T>
void axis_angle_to_matrix(const T* v, T* r) {
  const T x = v[0], y = v[1], z = v[2];
  const T theta2 = x * x + y * y + z * z;
  const T theta = std::sqrt(theta2);
  T a, b;
  if (theta < T(1e-3)) {
    a = T(1) - theta2 / T(6) + theta2 * theta2 / T(120);
    b = T(0.5) - theta2 / T(24) + theta2 * theta2 / T(720);
  } else {
    const T half_sin = std::sin(theta * T(0.5)) / theta;
    a = std::sin(theta) / theta;
    b = T(2) * half_sin * half_sin;
  }
  // R = I (1 - b |v|^2) + a K + b v v^T.
  const T diag = T(1) - b * theta2;
  r[0] = diag + b * (x * x);
  r[1] = a * -z + b * (x * y);
  r[2] = a * y + b * (x * z);
  r[3] = a * z + b * (y * x);
  r[4] = diag + b * (y * y);
  r[5] = a * -x + b * (y * z);
  r[6] = a * -y + b * (z * x);
  r[7] = a * x + b * (z * y);
  r[8] = diag + b * (z * z);
}

template <typename T>
void matrix_to_quaternion(const T* m, T* q) {
  const T m00 = m[0], m01 = m[1], m02 = m[2], m10 = m[3], m11 = m[4], m12 = m[5], m20 = m[6], m21 = m[7], m22 = m[8];
  const T t[4] = {T(1) + m00 + m11 + m22, T(1) + m00 - m11 - m22, T(1) - m00 + m11 - m22, T(1) - m00 - m11 + m22};
  int best = 0;  // the first largest t_i, as argmax
  for (int i = 1; i < 4; ++i)
    if (t[i] > t[best]) best = i;
  T c[4];
  if (best == 0) {
    c[0] = t[0], c[1] = m21 - m12, c[2] = m02 - m20, c[3] = m10 - m01;
  } else if (best == 1) {
    c[0] = m21 - m12, c[1] = t[1], c[2] = m01 + m10, c[3] = m02 + m20;
  } else if (best == 2) {
    c[0] = m02 - m20, c[1] = m01 + m10, c[2] = t[2], c[3] = m12 + m21;
  } else {
    c[0] = m10 - m01, c[1] = m02 + m20, c[2] = m12 + m21, c[3] = t[3];
  }
  const T scale = T(2) * std::sqrt(std::max(t[best], T(0.1)));
  for (int i = 0; i < 4; ++i) c[i] = c[i] / scale;
  const T n = std::max(std::sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2] + c[3] * c[3]), T(1e-12));
  const T sign = c[0] / n < 0 ? T(-1) : T(1);
  for (int i = 0; i < 4; ++i) q[i] = sign * (c[i] / n);
}

template <typename T>
void quaternion_to_axis_angle(const T* quaternion, T* v) {
  const T* p = quaternion;
  const T len = std::max(std::sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2] + p[3] * p[3]), T(1e-12));
  T q[4];
  for (int i = 0; i < 4; ++i) q[i] = p[i] / len;
  if (q[0] < 0)
    for (T& e : q) e = -e;  // w >= 0: angle in [0, pi]
  const T w = q[0];
  const T n = std::sqrt(q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
  const T factor = n < T(1e-4) ? T(2) / w * (T(1) - n * n / (T(3) * w * w)) : T(2) * std::atan2(n, w) / n;
  for (int i = 0; i < 3; ++i) v[i] = q[i + 1] * factor;
}

template <typename T>
void matrix_to_axis_angle(const T* m, T* v) {
  T q[4];
  matrix_to_quaternion(m, q);
  quaternion_to_axis_angle(q, v);
}

template <typename T>
void matmul(const T* a, const T* b, T* c) {
  for (int i = 0; i < 3; ++i)
    for (int k = 0; k < 3; ++k) c[i * 3 + k] = a[i * 3] * b[k] + a[i * 3 + 1] * b[3 + k] + a[i * 3 + 2] * b[6 + k];
}

template <typename T>
void matvec(const T* m, const T* v, T* out) {
  for (int i = 0; i < 3; ++i) out[i] = m[i * 3] * v[0] + m[i * 3 + 1] * v[1] + m[i * 3 + 2] * v[2];
}

namespace {

template <typename T>
void elementary(int axis, T angle, T* r) {
  const T c = std::cos(angle), s = std::sin(angle);
  if (axis == 0) {
    const T e[9] = {1, 0, 0, 0, c, -s, 0, s, c};
    std::copy(e, e + 9, r);
  } else if (axis == 1) {
    const T e[9] = {c, 0, s, 0, 1, 0, -s, 0, c};
    std::copy(e, e + 9, r);
  } else {
    const T e[9] = {c, -s, 0, s, c, 0, 0, 0, 1};
    std::copy(e, e + 9, r);
  }
}

}  // namespace

template <typename T>
void euler_to_matrix(const T* angles, const std::array<int, 3>& axes, T* matrix) {
  T e0[9], e1[9], e01[9];
  elementary(axes[0], angles[0], e0);
  elementary(axes[1], angles[1], e1);
  matmul(e0, e1, e01);
  elementary(axes[2], angles[2], e0);
  matmul(e01, e0, matrix);
}

template void axis_angle_to_matrix<float>(const float*, float*);
template void axis_angle_to_matrix<double>(const double*, double*);
template void matrix_to_quaternion<float>(const float*, float*);
template void matrix_to_quaternion<double>(const double*, double*);
template void quaternion_to_axis_angle<float>(const float*, float*);
template void quaternion_to_axis_angle<double>(const double*, double*);
template void matrix_to_axis_angle<float>(const float*, float*);
template void matrix_to_axis_angle<double>(const double*, double*);
template void euler_to_matrix<float>(const float*, const std::array<int, 3>&, float*);
template void euler_to_matrix<double>(const double*, const std::array<int, 3>&, double*);
template void matmul<float>(const float*, const float*, float*);
template void matmul<double>(const double*, const double*, double*);
template void matvec<float>(const float*, const float*, float*);
template void matvec<double>(const double*, const double*, double*);

}  // namespace rot3

torch::Tensor axis_angle_to_matrix(const torch::Tensor& axis_angle) {
  TORCH_CHECK(axis_angle.size(-1) == 3, "axis_angle_to_matrix: expected [..., 3], got ", axis_angle.sizes());
  if (plain_conversion(axis_angle))
    return plain_map(axis_angle, 3, {3, 3}, [](const auto* in, auto* out) { rot3::axis_angle_to_matrix(in, out); });
  return axis_angle_to_matrix_tensor_ops(axis_angle);
}

torch::Tensor axis_angle_to_matrix_tensor_ops(const torch::Tensor& axis_angle) {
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
  if (plain_conversion(quaternion))
    return plain_map(quaternion, 4, {3}, [](const auto* in, auto* out) { rot3::quaternion_to_axis_angle(in, out); });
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
  return matrix_of({1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y), 2 * (x * y + w * z),
                    1 - 2 * (x * x + z * z), 2 * (y * z - w * x), 2 * (x * z - w * y), 2 * (y * z + w * x),
                    1 - 2 * (x * x + y * y)});
}

torch::Tensor matrix_to_quaternion(const torch::Tensor& matrix) {
  TORCH_CHECK(matrix.dim() >= 2 && matrix.size(-1) == 3 && matrix.size(-2) == 3,
              "matrix_to_quaternion: expected [..., 3, 3], got ", matrix.sizes());
  if (plain_conversion(matrix))
    return plain_map(matrix, 9, {4}, [](const auto* in, auto* out) { rot3::matrix_to_quaternion(in, out); });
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
  auto t = torch::stack({t0, t1, t2, t3}, -1);                                                    // [..., 4]
  auto cands = torch::stack({c0, c1, c2, c3}, -2) / (2 * t.clamp_min(0.1).sqrt()).unsqueeze(-1);  // [..., 4, 4]
  auto best = t.argmax(-1, true).unsqueeze(-1);                                                   // [..., 1, 1]
  auto sizes = cands.sizes().vec();
  sizes[sizes.size() - 2] = 1;
  auto q = cands.gather(-2, best.expand(sizes)).squeeze(-2);
  q = normalized(q);
  return torch::where(q.narrow(-1, 0, 1) < 0, -q, q);
}

torch::Tensor matrix_to_axis_angle(const torch::Tensor& matrix) {
  if (plain_conversion(matrix) && matrix.dim() >= 2 && matrix.size(-1) == 3 && matrix.size(-2) == 3)
    return plain_map(matrix, 9, {3}, [](const auto* in, auto* out) { rot3::matrix_to_axis_angle(in, out); });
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
  if (plain_conversion(angles))
    return plain_map(angles, 3, {3, 3}, [&](const auto* in, auto* out) { rot3::euler_to_matrix(in, axes, out); });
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
