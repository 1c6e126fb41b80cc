// Rotation conversions on torch tensors, batched over any leading dims, float32 or float64.
// Conventions: matrices act on column vectors (v' = R v); quaternions are (w, x, y, z) with the
// returned quaternions normalised and w >= 0; axis-angle is axis * angle in radians; 6D is the first two
// matrix columns (Zhou et al. 2019) concatenated as [c0 | c1].
// Speed: a tensor op costs about a microsecond whatever its size, and these conversions are dozens of ops. On
// CPU float64 inputs that autograd does not track, the conversions marked [plain] run the same formulas as loops
// over the values instead (the rot3:: kernels below, split over LibTorch's threads); the results equal the
// tensor formulas' to double rounding. Anything else (float32, CUDA, a tensor that requires grad) takes the tensor
// ops: float32 results stay bit for bit what they were (rotations.cpp says why).
#pragma once

#include <array>
#include <string>

#include <torch/types.h>

namespace ude2 {

// [..., 3] -> [..., 3, 3] (Rodrigues; Taylor terms near 0). [plain]
torch::Tensor axis_angle_to_matrix(const torch::Tensor& axis_angle);
// The same as elementwise tensor ops on every input (LibTorch's vectorised sin), never as loops: the synthetic
// world's definition of its float32 joint positions, which the loops would change in the last bit.
torch::Tensor axis_angle_to_matrix_tensor_ops(const torch::Tensor& axis_angle);
// [..., 3, 3] -> [..., 3] with angles in [0, pi] (through quaternions, stable near 0 and pi). [plain]
torch::Tensor matrix_to_axis_angle(const torch::Tensor& matrix);

// [..., 3] -> [..., 4]
torch::Tensor axis_angle_to_quaternion(const torch::Tensor& axis_angle);
// [..., 4] -> [..., 3]; q and -q give the same rotation (angle in [0, pi]). [plain]
torch::Tensor quaternion_to_axis_angle(const torch::Tensor& quaternion);
// [..., 4] (need not be normalised) -> [..., 3, 3]
torch::Tensor quaternion_to_matrix(const torch::Tensor& quaternion);
// [..., 3, 3] -> [..., 4] (Shepperd's method: the best-conditioned of four candidate formulas). [plain]
torch::Tensor matrix_to_quaternion(const torch::Tensor& matrix);
// Hamilton product a * b, [..., 4] each (broadcasting).
torch::Tensor quaternion_multiply(const torch::Tensor& a, const torch::Tensor& b);

// [..., 3, 3] -> [..., 6]
torch::Tensor matrix_to_rot6d(const torch::Tensor& matrix);
// [..., 6] -> [..., 3, 3] by Gram-Schmidt on the two columns.
torch::Tensor rot6d_to_matrix(const torch::Tensor& rot6d);

// Euler angles as BVH channels use them. `order` is three distinct letters of "XYZ" (e.g. "ZXY"); angles[..., i]
// is the angle (radians) about axis order[i], and R = R_order[0](a0) * R_order[1](a1) * R_order[2](a2)
// (intrinsic rotations in the listed order). UserError for a bad order. [plain]
torch::Tensor euler_to_matrix(const torch::Tensor& angles, const std::string& order);
// Inverse of euler_to_matrix: middle angle in [-pi/2, pi/2], others in (-pi, pi]; at gimbal lock the last
// angle is 0.
torch::Tensor matrix_to_euler(const torch::Tensor& matrix, const std::string& order);

// Batched 3x3 matrix product a @ b ([..., 3, 3] each, broadcasting) by elementwise ops: BLAS bmm on tiny
// matrices costs about a microsecond per matrix, this costs a few ops for the whole batch.
torch::Tensor matmul3(const torch::Tensor& a, const torch::Tensor& b);
// Batched matrix-vector product m @ v, m [..., 3, 3], v [..., 3] (broadcasting).
torch::Tensor matvec3(const torch::Tensor& m, const torch::Tensor& v);

// Spherical interpolation from q0 (t = 0) to q1 (t = 1) along the shorter arc. q0, q1 [..., 4] normalised;
// t broadcastable to [...] (one weight per quaternion). Falls back to normalised lerp for nearly equal inputs.
torch::Tensor quaternion_slerp(const torch::Tensor& q0, const torch::Tensor& q1, const torch::Tensor& t);

// A CPU float32/float64 tensor that autograd does not track: forward_kinematics and the [plain] conversions run
// as loops on it.
bool plain_rotations(const torch::Tensor& t);

// One rotation at a time on plain arrays (row-major 3x3 matrices), float or double: the formulas of the tensor
// functions above, for loops that convert thousands of small rotations (BVH reading, forward kinematics).
namespace rot3 {
template <typename T>
void axis_angle_to_matrix(const T* axis_angle, T* matrix);
template <typename T>
void matrix_to_quaternion(const T* matrix, T* quaternion);
template <typename T>
void quaternion_to_axis_angle(const T* quaternion, T* axis_angle);
template <typename T>
void matrix_to_axis_angle(const T* matrix, T* axis_angle);
// `axes`: the order's axes (0 = x, 1 = y, 2 = z), e.g. {2, 0, 1} for "ZXY"; angles in radians.
template <typename T>
void euler_to_matrix(const T* angles, const std::array<int, 3>& axes, T* matrix);
// c = a b (c may not alias a or b).
template <typename T>
void matmul(const T* a, const T* b, T* c);
// out = m v (out may not alias v).
template <typename T>
void matvec(const T* m, const T* v, T* out);
}  // namespace rot3

// The axes of an Euler order ("ZXY" -> {2, 0, 1}); UserError for a bad order.
std::array<int, 3> euler_axes(const std::string& order);

}  // namespace ude2
