#include "io/motion_file.h"

#include <torch/torch.h>

#include <cstring>
#include <filesystem>
#include <map>
#include <sstream>

#include "core/error.h"
#include "core/fs.h"
#include "io/bvh.h"
#include "io/npy.h"
#include "io/pickle.h"
#include "motion/fk.h"
#include "motion/skeleton.h"

namespace ude2::io {

FileKind sniff(const std::string& path) {
  const std::string head = fs::read_prefix(path, 256);
  auto starts = [&](const std::string& p) { return head.compare(0, p.size(), p) == 0; };
  std::string trimmed = head;
  const size_t first = trimmed.find_first_not_of(" \t\r\n\xef\xbb\xbf");
  trimmed = first == std::string::npos ? "" : trimmed.substr(first);
  if (trimmed.rfind("HIERARCHY", 0) == 0) return FileKind::bvh;
  if (starts("\x93NUMPY")) return FileKind::npy;
  if (starts("PK\x03\x04") || starts("PK\x05\x06")) return FileKind::npz;
  if (!head.empty() && static_cast<unsigned char>(head[0]) == 0x80) return FileKind::pickle;
  if (head.find("ooTextFile") != std::string::npos || head.find("TextGrid") != std::string::npos ||
      (head.size() > 2 && (unsigned char)head[0] == 0xFE && (unsigned char)head[1] == 0xFF) ||
      (head.size() > 2 && (unsigned char)head[0] == 0xFF && (unsigned char)head[1] == 0xFE))
    return FileKind::textgrid;
  return FileKind::other;
}

namespace {

std::string joint_names_bytes(const Skeleton& s) {
  std::string out;
  for (size_t i = 0; i < s.joints.size(); ++i) out += (i ? "\n" : "") + s.joints[i];
  return out;
}

}  // namespace

void write_motion_npz(const std::string& path, const MotionClip& clip, bool with_joints) {
  clip.validate(path);
  std::map<std::string, torch::Tensor> a;
  const int64_t t = clip.num_frames();
  a["trans"] = clip.root_translation.to(torch::kFloat).contiguous();
  a["poses"] = clip.rotations.to(torch::kFloat).reshape({t, -1}).contiguous();
  a["fps"] = torch::tensor(clip.fps, torch::kDouble);
  a["parents"] = torch::tensor(clip.skeleton.parents, torch::kLong);
  a["offsets"] = clip.skeleton.offsets.to(torch::kFloat).contiguous();
  a["metres_per_unit"] = torch::tensor(clip.skeleton.metres_per_unit, torch::kDouble);
  const std::string names = joint_names_bytes(clip.skeleton);
  auto bytes = torch::empty({static_cast<int64_t>(names.size())}, torch::kUInt8);
  std::memcpy(bytes.data_ptr<uint8_t>(), names.data(), names.size());
  a["joint_names"] = bytes;
  if (clip.joint_offsets.defined()) a["joint_offsets"] = clip.joint_offsets.to(torch::kFloat).contiguous();
  if (!clip.skeleton.end_sites.empty()) {
    std::vector<int64_t> flags(clip.skeleton.end_sites.begin(), clip.skeleton.end_sites.end());
    a["end_sites"] = torch::tensor(flags, torch::kLong).to(torch::kUInt8);
  }
  if (with_joints) a["joints"] = joint_positions(clip).to(torch::kFloat).contiguous();
  write_npz(path, a);
}

MotionClip read_motion_npz(const std::string& path, const std::string& skeleton_preset_name) {
  const auto a = read_npz(path);
  MotionClip c;
  if (a.count("parents") && a.count("offsets") && a.count("joint_names")) {
    const auto& names = a.at("joint_names");
    std::string text(reinterpret_cast<const char*>(names.to(torch::kUInt8).contiguous().data_ptr<uint8_t>()),
                     static_cast<size_t>(names.numel()));
    std::stringstream ss(text);
    for (std::string n; std::getline(ss, n, '\n');) c.skeleton.joints.push_back(n);
    const auto parents = a.at("parents").to(torch::kLong).contiguous();
    c.skeleton.parents.assign(parents.data_ptr<int64_t>(), parents.data_ptr<int64_t>() + parents.numel());
    c.skeleton.offsets = a.at("offsets").to(torch::kFloat);
    c.skeleton.metres_per_unit = a.count("metres_per_unit") ? a.at("metres_per_unit").item<double>() : 1.0;
    c.skeleton.name = std::filesystem::path(path).stem().string();
    if (a.count("end_sites")) {
      const auto flags = a.at("end_sites").to(torch::kLong).contiguous();
      for (int64_t i = 0; i < flags.numel(); ++i) c.skeleton.end_sites.push_back(flags.data_ptr<int64_t>()[i] != 0);
    }
    if (a.count("joint_offsets")) c.joint_offsets = a.at("joint_offsets").to(torch::kFloat);
    c.fps = a.count("fps") ? a.at("fps").item<double>() : 30.0;
  } else {
    if (skeleton_preset_name.empty())
      throw UserError(path + ": npz has no skeleton (parents/offsets/joint_names); give --skeleton smpl24 or smplx55");
    c.skeleton = skeleton_preset(skeleton_preset_name);
    double fps = 0;
    for (const char* key : {"fps", "mocap_framerate", "mocap_frame_rate"})
      if (a.count(key)) fps = a.at(key).to(torch::kDouble).item<double>();
    if (fps <= 0) throw UserError(path + ": no frame rate entry (fps, mocap_framerate or mocap_frame_rate)");
    c.fps = fps;
  }
  const auto& poses = require(a, "poses", path);
  const auto& trans = require(a, "trans", path);
  const int64_t t = poses.size(0);
  const int64_t j = c.skeleton.num_joints();
  if (poses.dim() != 2 || poses.size(1) < 3 * std::min<int64_t>(j, 22) || poses.size(1) % 3 != 0)
    throw UserError(path + ": poses " + c10::str(poses.sizes()) + ": expected [T, 3 * joints]");
  auto rot = torch::zeros({t, j, 3});
  const int64_t src = std::min<int64_t>(poses.size(1) / 3, j);
  rot.slice(1, 0, src) = poses.to(torch::kFloat).reshape({t, -1, 3}).slice(1, 0, src);
  c.rotations = rot;
  c.root_translation = trans.to(torch::kFloat).reshape({t, 3});
  c.validate(path);
  return c;
}

MotionClip read_motion(const std::string& path, const std::string& skeleton) {
  switch (sniff(path)) {
    case FileKind::bvh: return read_bvh(path);
    case FileKind::npz: return read_motion_npz(path, skeleton);
    case FileKind::pickle: {
      const auto pkl = read_pickle(path);
      const auto poses = require(pkl, "smpl_poses", path).as_tensor(path + ": smpl_poses");
      auto trans = require(pkl, "smpl_trans", path).as_tensor(path + ": smpl_trans").to(torch::kFloat);
      if (const auto* s = pkl.find("smpl_scaling")) trans = trans / s->as_tensor(path).reshape({-1})[0].item<double>();
      MotionClip c;
      c.skeleton = skeleton_preset("smpl24");
      c.fps = 60.0;
      c.rotations = poses.to(torch::kFloat).reshape({poses.size(0), 24, 3});
      c.root_translation = trans.reshape({poses.size(0), 3});
      c.validate(path);
      return c;
    }
    default: throw UserError(path + ": not a motion file (expected BVH, a motion npz or an AIST++ pickle)");
  }
}

}  // namespace ude2::io
