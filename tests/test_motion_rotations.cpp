#include <catch2/catch.hpp>

#include <cmath>

#include "core/error.h"
#include "motion/rotations.h"

using namespace ude2;
using Catch::Matchers::Contains;

namespace {

constexpr double kPi = 3.14159265358979323846;

double max_abs(const torch::Tensor& a, const torch::Tensor& b) { return (a - b).abs().max().item<double>(); }

// Random axis-angles plus the hard cases: angles 0, 1e-7, pi - 1e-6 and pi about assorted axes.
torch::Tensor test_axis_angles(torch::Dtype dtype) {
  torch::manual_seed(7);
  auto axes = torch::randn({64, 3}, torch::kDouble);
  axes = axes / axes.norm(2, -1, true);
  auto angles = torch::rand({64, 1}, torch::kDouble) * kPi;
  const double special[] = {0.0, 1e-7, kPi - 1e-6, kPi, 1e-3, 2.0};
  for (int i = 0; i < 6; ++i) angles[i][0] = special[i];
  // Also exactly on the coordinate axes at pi (where the w-based formula would divide by 0).
  axes[6] = torch::tensor({1.0, 0.0, 0.0}, torch::kDouble);
  angles[6][0] = kPi;
  axes[7] = torch::tensor({0.0, 0.0, 1.0}, torch::kDouble);
  angles[7][0] = kPi - 1e-6;
  return (axes * angles).to(dtype);
}

torch::Tensor elementary(char axis, double a) {
  const double c = std::cos(a), s = std::sin(a);
  if (axis == 'X') return torch::tensor({1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c}, torch::kDouble).view({3, 3});
  if (axis == 'Y') return torch::tensor({c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c}, torch::kDouble).view({3, 3});
  return torch::tensor({c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0}, torch::kDouble).view({3, 3});
}

}  // namespace

TEST_CASE("axis_angle_to_matrix: 90 degrees about z maps x to y", "[rotations]") {
  auto r = axis_angle_to_matrix(torch::tensor({0.0, 0.0, kPi / 2}, torch::kDouble));
  auto x = torch::tensor({1.0, 0.0, 0.0}, torch::kDouble);
  auto y = r.matmul(x);
  CHECK(max_abs(y, torch::tensor({0.0, 1.0, 0.0}, torch::kDouble)) < 1e-12);
  // 180 degrees about x: y -> -y, z -> -z.
  auto rx = axis_angle_to_matrix(torch::tensor({kPi, 0.0, 0.0}, torch::kDouble));
  CHECK(max_abs(rx, torch::tensor({1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0}, torch::kDouble).view({3, 3})) <
        1e-12);
  // Zero rotation is the identity, and a tiny one is I + [v]x to first order.
  CHECK(max_abs(axis_angle_to_matrix(torch::zeros({3}, torch::kDouble)), torch::eye(3, torch::kDouble)) == 0.0);
  auto tiny = axis_angle_to_matrix(torch::tensor({0.0, 0.0, 1e-7}, torch::kDouble));
  CHECK(tiny[1][0].item<double>() == Approx(1e-7).epsilon(1e-9));
  CHECK(tiny[0][1].item<double>() == Approx(-1e-7).epsilon(1e-9));
}

TEST_CASE("quaternions: hand-computed values and the Hamilton product", "[rotations]") {
  auto q = axis_angle_to_quaternion(torch::tensor({0.0, 0.0, kPi / 2}, torch::kDouble));
  const double h = std::sqrt(0.5);
  CHECK(max_abs(q, torch::tensor({h, 0.0, 0.0, h}, torch::kDouble)) < 1e-12);
  // Two quarter turns about z make a half turn: (0, 0, 0, 1).
  CHECK(max_abs(quaternion_multiply(q, q), torch::tensor({0.0, 0.0, 0.0, 1.0}, torch::kDouble)) < 1e-12);
  // The product matches the matrix product.
  auto q2 = axis_angle_to_quaternion(torch::tensor({0.3, -0.2, 0.9}, torch::kDouble));
  CHECK(max_abs(quaternion_to_matrix(quaternion_multiply(q, q2)),
                quaternion_to_matrix(q).matmul(quaternion_to_matrix(q2))) < 1e-12);
}

TEST_CASE("round trips axis-angle, matrix, quaternion, 6D incl. angles 0, 1e-7, pi - 1e-6, pi", "[rotations]") {
  for (auto dtype : {torch::kDouble, torch::kFloat32}) {
    const double tol = dtype == torch::kDouble ? 1e-9 : 2e-5;
    INFO("dtype " << c10::toString(dtype));
    auto aa = test_axis_angles(dtype);
    auto m = axis_angle_to_matrix(aa);
    // Orthonormal with det +1.
    CHECK(max_abs(m.matmul(m.transpose(-1, -2)), torch::eye(3, aa.options()).expand({64, 3, 3})) < tol);
    CHECK(max_abs(torch::linalg_det(m), torch::ones({64}, aa.options())) < tol);

    auto aa_back = matrix_to_axis_angle(m);
    CHECK(torch::isfinite(aa_back).all().item<bool>());
    // Compare as matrices: at exactly pi, v and -v are the same rotation.
    CHECK(max_abs(axis_angle_to_matrix(aa_back), m) < tol);
    // Away from pi the axis-angle itself comes back.
    auto away = aa.norm(2, -1) < kPi - 1e-3;
    CHECK(max_abs(aa_back.index({away}), aa.index({away})) < tol);
    // Small angles keep their relative precision (no 0/0 or cancellation).
    CHECK(aa_back[1][0].item<double>() == Approx(aa[1][0].item<double>()).epsilon(1e-5));

    auto q = matrix_to_quaternion(m);
    CHECK(max_abs(q.norm(2, -1), torch::ones({64}, aa.options())) < tol);
    CHECK((q.select(-1, 0) >= 0).all().item<bool>());
    CHECK(max_abs(quaternion_to_matrix(q), m) < tol);
    CHECK(max_abs(axis_angle_to_matrix(quaternion_to_axis_angle(axis_angle_to_quaternion(aa))), m) < tol);
    // q and -q are one rotation.
    CHECK(max_abs(axis_angle_to_matrix(quaternion_to_axis_angle(-q)), m) < tol);

    auto r6 = matrix_to_rot6d(m);
    CHECK(r6.sizes() == torch::IntArrayRef({64, 6}));
    CHECK(max_abs(rot6d_to_matrix(r6), m) < tol);
    // Gram-Schmidt repairs a perturbed, unnormalised 6D vector into a rotation.
    auto noisy = rot6d_to_matrix(r6 * 3.0 + 0.01 * torch::randn_like(r6));
    CHECK(max_abs(noisy.matmul(noisy.transpose(-1, -2)), torch::eye(3, aa.options()).expand({64, 3, 3})) < tol * 10);
  }
}

TEST_CASE("rotations are batched over any leading dims", "[rotations]") {
  auto aa = torch::randn({2, 3, 4, 3}, torch::kDouble);
  auto m = axis_angle_to_matrix(aa);
  CHECK(m.sizes() == torch::IntArrayRef({2, 3, 4, 3, 3}));
  CHECK(matrix_to_quaternion(m).sizes() == torch::IntArrayRef({2, 3, 4, 4}));
  CHECK(matrix_to_euler(m, "ZXY").sizes() == torch::IntArrayRef({2, 3, 4, 3}));
  CHECK(max_abs(m[1][2][3], axis_angle_to_matrix(aa[1][2][3])) < 1e-12);
}

TEST_CASE("Euler angles in all six orders equal products of elementary matrices and invert", "[rotations]") {
  const double a = 0.3, b = -1.1, c = 2.5;
  for (std::string order : {"XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"}) {
    INFO("order " << order);
    auto expected = elementary(order[0], a).matmul(elementary(order[1], b)).matmul(elementary(order[2], c));
    auto angles = torch::tensor({a, b, c}, torch::kDouble);
    auto m = euler_to_matrix(angles, order);
    CHECK(max_abs(m, expected) < 1e-12);
    CHECK(max_abs(matrix_to_euler(m, order), angles) < 1e-10);

    // Random angles round trip through the matrix (middle angle in [-pi/2, pi/2]).
    torch::manual_seed(3);
    auto rnd = (torch::rand({100, 3}, torch::kDouble) * 2 - 1) * kPi;
    auto mm = euler_to_matrix(rnd, order);
    CHECK(max_abs(euler_to_matrix(matrix_to_euler(mm, order), order), mm) < 1e-9);
    auto mid = matrix_to_euler(mm, order).select(-1, 1);
    CHECK(mid.abs().max().item<double>() <= kPi / 2 + 1e-12);

    // Gimbal lock: middle angle +-90 degrees still reproduces the matrix.
    auto lock = euler_to_matrix(torch::tensor({{0.4, kPi / 2, -0.7}, {1.0, -kPi / 2, 0.2}}, torch::kDouble), order);
    auto back = matrix_to_euler(lock, order);
    CHECK(torch::isfinite(back).all().item<bool>());
    CHECK(max_abs(euler_to_matrix(back, order), lock) < 1e-9);
    // float32 too.
    CHECK(max_abs(euler_to_matrix(matrix_to_euler(mm.to(torch::kFloat32), order), order), mm.to(torch::kFloat32)) <
          1e-5);
  }
  // "ZXY" (BVH "Zrotation Xrotation Yrotation") is R = Rz Rx Ry: hand-computed for 90 degrees each.
  auto m = euler_to_matrix(torch::tensor({kPi / 2, kPi / 2, 0.0}, torch::kDouble), "ZXY");
  // Rz(90) Rx(90) maps y -> z (Rx) -> z (Rz keeps z).
  CHECK(max_abs(m.matmul(torch::tensor({0.0, 1.0, 0.0}, torch::kDouble)),
                torch::tensor({0.0, 0.0, 1.0}, torch::kDouble)) < 1e-12);
  // and x -> x (Rx) -> y (Rz).
  CHECK(max_abs(m.matmul(torch::tensor({1.0, 0.0, 0.0}, torch::kDouble)),
                torch::tensor({0.0, 1.0, 0.0}, torch::kDouble)) < 1e-12);
}

TEST_CASE("Euler order errors name the order", "[rotations]") {
  auto angles = torch::zeros({3});
  CHECK_THROWS_WITH(euler_to_matrix(angles, "XXZ"), Contains("'XXZ'") && Contains("three distinct letters"));
  CHECK_THROWS_WITH(matrix_to_euler(torch::eye(3), "AB"), Contains("'AB'"));
  CHECK_THROWS_AS(euler_to_matrix(angles, "ZXYX"), UserError);
}

TEST_CASE("slerp: endpoints, halfway about one axis, shorter arc, nearly equal inputs", "[rotations]") {
  auto q0 = axis_angle_to_quaternion(torch::zeros({3}, torch::kDouble));
  auto q1 = axis_angle_to_quaternion(torch::tensor({0.0, 0.0, kPi / 2}, torch::kDouble));
  auto t = torch::tensor(0.5, torch::kDouble);
  auto half = quaternion_slerp(q0, q1, t);
  CHECK(max_abs(quaternion_to_axis_angle(half), torch::tensor({0.0, 0.0, kPi / 4}, torch::kDouble)) < 1e-12);
  CHECK(max_abs(quaternion_slerp(q0, q1, torch::tensor(0.0, torch::kDouble)), q0) < 1e-12);
  CHECK(max_abs(quaternion_slerp(q0, q1, torch::tensor(1.0, torch::kDouble)), q1) < 1e-12);
  // -q1 is the same rotation: the result is the same rotation (shorter arc).
  auto flipped = quaternion_slerp(q0, -q1, t);
  CHECK(max_abs(quaternion_to_matrix(flipped), quaternion_to_matrix(half)) < 1e-12);
  // Constant angular rate: a quarter of the way is pi/8.
  auto quarter = quaternion_slerp(q0, q1, torch::tensor(0.25, torch::kDouble));
  CHECK(quaternion_to_axis_angle(quarter)[2].item<double>() == Approx(kPi / 8).epsilon(1e-12));
  // Identical inputs: no 0/0.
  auto same = quaternion_slerp(q1, q1, t);
  CHECK(max_abs(same, q1) < 1e-12);
  // Batched: [5, 4] with one weight each.
  auto qa = axis_angle_to_quaternion(torch::randn({5, 3}, torch::kDouble));
  auto qb = axis_angle_to_quaternion(torch::randn({5, 3}, torch::kDouble));
  auto w = torch::linspace(0, 1, 5, torch::kDouble);
  auto out = quaternion_slerp(qa, qb, w);
  CHECK(out.sizes() == torch::IntArrayRef({5, 4}));
  CHECK(max_abs(out[0], qa[0]) < 1e-12);
  CHECK(max_abs(quaternion_to_matrix(out[4]), quaternion_to_matrix(qb[4])) < 1e-12);
}

TEST_CASE("plain loops equal the tensor formulas (float64 and float32), hard cases, all orders", "[rotations]") {
  // A tensor that requires grad takes the tensor ops; the same values without grad take the plain loops. In
  // float32 the loops' std::sin and LibTorch's vectorised sin differ in the last bits: a few ulps of 1.
  const auto tensor_path = [](const torch::Tensor& t) { return t.detach().clone().requires_grad_(true); };
  for (auto dtype : {torch::kDouble, torch::kFloat32}) {
    INFO("dtype " << dtype);
    const double tol = dtype == torch::kDouble ? 1e-12 : 5e-7;
    // 300 x 64 rotations: more than one parallel task of the plain loops.
    auto aa = test_axis_angles(dtype).repeat({300, 1}).view({300, 64, 3});
    CHECK(plain_rotations(aa));
    CHECK_FALSE(plain_rotations(tensor_path(aa)));

    const auto m = axis_angle_to_matrix(aa);
    const auto m_ref = axis_angle_to_matrix(tensor_path(aa)).detach();
    CHECK(m.sizes() == m_ref.sizes());
    CHECK(max_abs(m, m_ref) <= tol);
    // The tensor-op form the synthetic world keeps is the tensor path's bits, with or without grad.
    CHECK(max_abs(axis_angle_to_matrix_tensor_ops(aa), m_ref) == 0);

    const auto q = matrix_to_quaternion(m);
    CHECK(max_abs(q, matrix_to_quaternion(tensor_path(m)).detach()) <= tol);
    // Near pi the axis-angle of -q and q differ in sign: compare through the matrices there, exactly elsewhere.
    const auto back = quaternion_to_axis_angle(q);
    const auto back_ref = quaternion_to_axis_angle(tensor_path(q)).detach();
    CHECK(max_abs(axis_angle_to_matrix(back), axis_angle_to_matrix(back_ref)) <= tol * 10);
    CHECK(max_abs(back.narrow(1, 8, 56), back_ref.narrow(1, 8, 56)) <= tol * 10);
    const auto direct = matrix_to_axis_angle(m);
    CHECK(max_abs(direct, back) == 0);
    CHECK(max_abs(direct.narrow(1, 8, 56), matrix_to_axis_angle(tensor_path(m)).detach().narrow(1, 8, 56)) <= tol * 10);

    torch::manual_seed(5);
    const auto angles = ((torch::rand({300, 3}, torch::kDouble) * 2 - 1) * kPi).to(dtype);
    for (std::string order : {"XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"}) {
      INFO("order " << order);
      CHECK(max_abs(euler_to_matrix(angles, order), euler_to_matrix(tensor_path(angles), order).detach()) <= tol);
    }
  }
  // A non-contiguous input reads the right values.
  auto wide = torch::randn({10, 6}, torch::kDouble);
  auto strided = wide.narrow(1, 1, 3);
  CHECK(max_abs(axis_angle_to_matrix(strided), axis_angle_to_matrix(strided.contiguous())) == 0);
  CHECK_THROWS_WITH(euler_to_matrix(torch::zeros({4, 3}), "XYX"), Contains("'XYX'"));
}
