#include <catch2/catch.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <functional>
#include <map>
#include <sstream>
#include <tuple>

#ifdef UDE2_HAVE_ASSIMP
#include <assimp/Importer.hpp>
#include <assimp/scene.h>
#endif

#include "core/error.h"
#include "core/fs.h"
#include "helpers.h"
#include "io/bvh.h"
#include "motion/fk.h"
#include "motion/rotations.h"
#include "synth/motion.h"

using namespace ude2;
using Catch::Matchers::Contains;
namespace stdfs = std::filesystem;

namespace {

constexpr double kPi = 3.14159265358979323846;

double max_abs(const torch::Tensor& a, const torch::Tensor& b) {
  return (a.to(torch::kDouble) - b.to(torch::kDouble)).abs().max().item<double>();
}

// Lines of a small BVH: a root with 6 channels (ZXY), one joint with 3 (XYZ), one End Site.
std::vector<std::string> small_lines() {
  return {"HIERARCHY",
          "ROOT Hips",
          "{",
          "\tOFFSET 1 2 3",
          "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
          "\tJOINT Chest",
          "\t{",
          "\t\tOFFSET 0 10 0",
          "\t\tCHANNELS 3 Xrotation Yrotation Zrotation",
          "\t\tEnd Site",
          "\t\t{",
          "\t\t\tOFFSET 0 5 0",
          "\t\t}",
          "\t}",
          "}",
          "MOTION",
          "Frames: 2",
          "Frame Time: 0.5",
          "0 0 0 0 0 0 0 0 0",
          "10 0 0 90 0 0 90 0 0"};  // line 20
}

std::string join(const std::vector<std::string>& lines, const char* eol = "\n") {
  std::string s;
  for (const auto& l : lines) s += l + eol;
  return s;
}

// Positions of joints `names` of clip `c` (FK), [T, names, 3].
torch::Tensor positions_by_name(const MotionClip& c, const std::vector<std::string>& names) {
  std::vector<int64_t> idx;
  for (const auto& n : names) idx.push_back(c.skeleton.require(n));
  return joint_positions(c).index_select(1, torch::tensor(idx, torch::kLong));
}

// Largest FK position difference between two clips relative to the first clip's body size.
double relative_fk_error(const MotionClip& a, const MotionClip& b) {
  auto pa = joint_positions(a);
  auto pb = positions_by_name(b, a.skeleton.joints);
  const double size =
      (std::get<0>(pa.amax(1, false).max(0)) - std::get<0>(pa.amin(1, false).min(0))).max().item<double>();
  return max_abs(pa, pb) / std::max(size, 1e-12);
}

std::vector<std::string> bandai_files(const std::string& root) {
  std::vector<std::string> files;
  for (const auto& e : stdfs::directory_iterator(root + "/bandai-namco-2/data")) {
    if (e.path().extension() == ".bvh") files.push_back(e.path().string());
  }
  std::sort(files.begin(), files.end());
  return files;
}

}  // namespace

TEST_CASE("a small hand-written BVH (tabs, CRLF) parses and its FK equals hand-computed positions", "[bvh]") {
  test::TempDir dir("bvh-small");
  for (const char* eol : {"\n", "\r\n"}) {
    const auto path = dir.write("small.bvh", join(small_lines(), eol));
    const auto raw = io::read_bvh_data(path);
    REQUIRE(raw.joints.size() == 3);
    CHECK(raw.joints[1].name == "Chest");
    CHECK(raw.joints[2].name == "Chest_end");
    CHECK(raw.joints[2].end_site);
    CHECK(raw.joints[2].parent == 1);
    CHECK(raw.num_channels() == 9);
    CHECK(raw.num_frames == 2);
    CHECK(raw.frame_time == 0.5);
    CHECK(io::rotation_order(raw.joints[0]) == "ZXY");
    CHECK(io::rotation_order(raw.joints[1]) == "XYZ");

    io::BvhReadOptions opt;
    opt.metres_per_unit = 0.01;
    const auto clip = io::read_bvh(path, opt);
    CHECK(clip.skeleton.name == "small");
    CHECK(clip.fps == 2.0);
    CHECK(clip.skeleton.metres_per_unit == 0.01);
    CHECK(clip.skeleton.is_end_site(2));
    CHECK(!clip.joint_offsets.defined());
    CHECK_NOTHROW(clip.validate("small"));
    // The root's position channels replace its OFFSET (1, 2, 3), as assimp and Blender read them.
    // Frame 0: root = channels = (0, 0, 0); Chest 10 up, its End Site 5 more.
    // Frame 1: root (10, 0, 0) turned 90 deg about z: Chest = root + Rz (0, 10, 0) = (0, 0, 0);
    // Chest turned 90 deg about x: End Site = Chest + Rz Rx (0, 5, 0) = Chest + (0, 0, 5).
    auto p = joint_positions(clip);
    auto expected = torch::tensor({0.0, 0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 15.0, 0.0,  //
                                   10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 5.0},
                                  torch::kDouble)
                        .view({2, 3, 3});
    CHECK(max_abs(p, expected) < 1e-5);
    CHECK(max_abs(clip.root_translation[1], torch::tensor({10.0, 0.0, 0.0})) < 1e-6);
  }
  // Without End Sites.
  const auto path = dir.write("small2.bvh", join(small_lines()));
  io::BvhReadOptions no_end;
  no_end.keep_end_sites = false;
  const auto clip = io::read_bvh(path, no_end);
  CHECK(clip.skeleton.num_joints() == 2);
  CHECK(clip.skeleton.end_sites.empty());
}

TEST_CASE("rotation channels compose in the listed order for every order", "[bvh]") {
  test::TempDir dir("bvh-orders");
  const double a = 30, b = -50, c = 70;
  const double d2r = 3.14159265358979323846 / 180;
  for (std::string order : {"XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"}) {
    INFO(order);
    auto lines = small_lines();
    lines[8] = std::string("\t\tCHANNELS 3 ") + order[0] + "rotation " + order[1] + "rotation " + order[2] + "rotation";
    lines[18] = "0 0 0 0 0 0 " + std::to_string(a) + " " + std::to_string(b) + " " + std::to_string(c);
    lines[19] = lines[18];
    const auto clip = io::read_bvh(dir.write("o.bvh", join(lines)));
    auto r = axis_angle_to_matrix(clip.rotations[0][1].to(torch::kDouble));
    auto expected = euler_to_matrix(torch::tensor({a * d2r, b * d2r, c * d2r}, torch::kDouble), order);
    CHECK(max_abs(r, expected) < 1e-6);
  }
}

TEST_CASE("non-root position channels: equal to OFFSET are constant, others per-frame offsets used by FK", "[bvh]") {
  test::TempDir dir("bvh-positions");
  auto lines = small_lines();
  lines[8] = "\t\tCHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation";
  lines[18] = "0 0 0 0 0 0 0 10 0 0 0 0";
  lines[19] = "0 0 0 0 0 0 0.000001 10 0 0 0 0";
  auto still = io::read_bvh(dir.write("still.bvh", join(lines)));
  CHECK(!still.joint_offsets.defined());
  lines[19] = "0 0 0 0 0 0 0 20 0 0 0 0";  // the Chest bone stretches to 20 in frame 2
  auto moving = io::read_bvh(dir.write("moving.bvh", join(lines)));
  REQUIRE(moving.joint_offsets.defined());
  CHECK(moving.joint_offsets.sizes() == torch::IntArrayRef({2, 3, 3}));
  auto p = joint_positions(moving);  // the root at its channels (0, 0, 0), not at its OFFSET (1, 2, 3)
  CHECK(max_abs(p[1][1], torch::tensor({0.0, 20.0, 0.0})) < 1e-5);
  CHECK(max_abs(p[1][2], torch::tensor({0.0, 25.0, 0.0})) < 1e-5);
  CHECK(max_abs(p[0][2], torch::tensor({0.0, 15.0, 0.0})) < 1e-5);

  // Written back with 6 channels on Chest, and FK survives the round trip.
  const auto out = dir.file("moving_out.bvh");
  io::write_bvh(out, moving);
  const auto raw = io::read_bvh_data(out);
  CHECK(raw.joints[1].channels.size() == 6);
  CHECK(relative_fk_error(moving, io::read_bvh(out)) < 1e-6);
}

TEST_CASE("write then read preserves FK; the writer is atomic and uses the requested order", "[bvh]") {
  test::TempDir dir("bvh-roundtrip");
  const auto clip = io::read_bvh(dir.write("small.bvh", join(small_lines())));
  for (const char* order : {"ZXY", "XYZ", "YZX"}) {
    io::BvhWriteOptions w;
    w.rotation_order = order;
    const auto out = dir.file(std::string("rt_") + order + ".bvh");
    io::write_bvh(out, clip, w);
    const auto raw = io::read_bvh_data(out);
    CHECK(io::rotation_order(raw.joints[1]) == order);
    CHECK(raw.joints[2].end_site);
    CHECK(raw.joints[0].offset == std::array<double, 3>{1, 2, 3});
    const auto back = io::read_bvh(out);
    CHECK(back.fps == 2.0);
    CHECK(relative_fk_error(clip, back) < 1e-6);
  }
  // An SMPL clip (joints not in depth-first order, leaves without End Sites) round trips by joint name.
  torch::manual_seed(9);
  MotionClip smpl;
  smpl.skeleton = smpl24();
  smpl.fps = 20;
  smpl.root_translation = torch::randn({5, 3});
  smpl.rotations = torch::randn({5, 24, 3});
  smpl.rotations[0][3] = torch::tensor({0.0f, 3.14159265f, 0.0f});  // a half turn
  smpl.rotations[1][5] = torch::tensor({0.0f, 0.0f, 1.5707963f});   // 90 degrees
  const auto out = dir.file("smpl.bvh");
  io::write_bvh(out, smpl);
  io::BvhReadOptions units;
  units.metres_per_unit = 1.0;
  const auto back = io::read_bvh(out, units);
  CHECK(back.skeleton.num_joints() == 24);
  CHECK(back.fps == 20);
  CHECK(relative_fk_error(smpl, back) < 1e-4);
  for (const auto& e : stdfs::directory_iterator(dir.path())) {
    CHECK(e.path().filename().string().find(".tmp-") == std::string::npos);
  }
  CHECK_THROWS_AS(io::write_bvh(dir.file("missing/dir/x.bvh"), smpl), UserError);
  io::BvhWriteOptions bad;
  bad.rotation_order = "XXY";
  CHECK_THROWS_WITH(io::write_bvh(dir.file("bad.bvh"), smpl, bad), Contains("'XXY'"));
}

TEST_CASE("BVH errors are user errors naming file and line", "[bvh]") {
  test::TempDir dir("bvh-errors");
  auto lines = small_lines();

  auto wrong_count = lines;
  wrong_count[19] = "10 0 0 90 0 0 90 0";
  auto p = dir.write("count.bvh", join(wrong_count));
  CHECK_THROWS_WITH(io::read_bvh(p), Contains(p + ":20: frame 2 has 8 values, expected 9"));

  auto truncated = lines;
  truncated.pop_back();
  p = dir.write("trunc.bvh", join(truncated));
  CHECK_THROWS_WITH(io::read_bvh(p), Contains(p + ":") && Contains("truncated file: 1 frames, expected 2"));

  p = dir.write("trunc_hier.bvh", join(std::vector<std::string>(lines.begin(), lines.begin() + 9)));
  CHECK_THROWS_WITH(io::read_bvh(p), Contains(p + ":") && Contains("end of file inside joint 'Chest'"));

  p = dir.write("trunc_motion.bvh", join(std::vector<std::string>(lines.begin(), lines.begin() + 15)));
  CHECK_THROWS_WITH(io::read_bvh(p), Contains("truncated file") && Contains("expected 'MOTION'"));

  auto no_brace = lines;
  no_brace[2] = "";
  p = dir.write("brace.bvh", join(no_brace));
  CHECK_THROWS_WITH(io::read_bvh(p), Contains(p + ":4: found 'OFFSET' after ROOT 'Hips', expected '{'"));

  auto bad_keyword = lines;
  bad_keyword[7] = "\t\tOFFSETS 0 10 0";
  p = dir.write("keyword.bvh", join(bad_keyword));
  CHECK_THROWS_WITH(io::read_bvh(p), Contains(p + ":8: unexpected 'OFFSETS' in joint 'Chest'"));

  auto channel = lines;
  channel[4] = "\tCHANNELS 6 Xposition Yposition Zposition Wrotation Xrotation Yrotation";
  p = dir.write("channel.bvh", join(channel));
  CHECK_THROWS_WITH(io::read_bvh(p), Contains(p + ":5: unknown channel 'Wrotation' in joint 'Hips'") &&
                                         Contains("expected one of Xposition"));

  auto nan_value = lines;
  nan_value[18] = "0 0 abc 0 0 0 0 0 0";
  p = dir.write("nonnum.bvh", join(nan_value));
  CHECK_THROWS_WITH(io::read_bvh(p), Contains(p + ":19: frame 1 value 3 'abc' is not a number"));

  auto bad_offset = lines;
  bad_offset[7] = "\t\tOFFSET 0 ten 0";
  p = dir.write("offset.bvh", join(bad_offset));
  CHECK_THROWS_WITH(io::read_bvh(p), Contains(p + ":8: OFFSET of joint 'Chest' is 'ten', expected a number"));

  // Frame lines past Frames: are ignored, as assimp and Blender do (the declared 2 are kept); a line that is not
  // a frame is still an error.
  auto extra = lines;
  extra.push_back("1 2 3 4 5 6 7 8 9");
  extra.push_back("");
  extra.push_back("9 8 7 6 5 4 3 2 1");
  p = dir.write("extra.bvh", join(extra));
  const auto lenient = io::read_bvh_data(p);
  CHECK(lenient.num_frames == 2);
  CHECK(lenient.frames.size() == 2 * 9);
  CHECK(io::read_bvh(p).num_frames() == 2);
  extra.push_back("1 2 3");
  p = dir.write("extra_short.bvh", join(extra));
  CHECK_THROWS_WITH(io::read_bvh(p), Contains(p + ":24: a line of 3 values after the 2 frames declared by Frames:, "
                                                  "expected frames of 9 values or the end of file"));
  extra.back() = "end";
  p = dir.write("extra_text.bvh", join(extra));
  CHECK_THROWS_WITH(io::read_bvh(p), Contains(p + ":24: frame 5 value 1 'end' is not a number"));

  auto bad_time = lines;
  bad_time[17] = "Frame Time: 0";
  p = dir.write("time.bvh", join(bad_time));
  CHECK_THROWS_WITH(io::read_bvh(p), Contains(p + ":18: Frame Time") && Contains("expected seconds > 0"));

  CHECK_THROWS_AS(io::read_bvh(dir.file("absent.bvh")), UserError);
  p = dir.write("empty.bvh", "");
  CHECK_THROWS_WITH(io::read_bvh(p), Contains(p + ":1: end of file at the start of the file, expected 'HIERARCHY'"));
}

TEST_CASE("units are guessed from the body size", "[bvh]") {
  CHECK(io::guess_metres_per_unit(1.7) == 1.0);
  CHECK(io::guess_metres_per_unit(165) == 0.01);
  CHECK(io::guess_metres_per_unit(1750) == 0.001);
  CHECK(io::guess_metres_per_unit(68) == 0.0254);
  CHECK(io::guess_metres_per_unit(30) == Approx(0.056444).epsilon(1e-4));
  CHECK(io::guess_metres_per_unit(0) == 1.0);
}

TEST_CASE("CMU 01_01.bvh loads, guesses CMU units and round trips", "[bvh]") {
  const auto data = test::shared_data();
  if (!ude2::test::have_input(!data.empty(), "../shared/data")) return;
  const auto path = data + "/bvh/01_01.bvh";
  const auto clip = io::read_bvh(path);
  CHECK_NOTHROW(clip.validate(path));
  int64_t real = 0;
  for (int64_t j = 0; j < clip.skeleton.num_joints(); ++j) real += clip.skeleton.is_end_site(j) ? 0 : 1;
  CHECK(real == 31);
  CHECK(clip.fps == 120);
  CHECK(clip.num_frames() == 2752);
  CHECK(clip.skeleton.joints[0] == "Hips");
  CHECK(clip.skeleton.metres_per_unit == Approx(0.0254 / 0.45));
  CHECK(!clip.joint_offsets.defined());
  test::TempDir dir("bvh-cmu");
  const auto out = dir.file("01_01.bvh");
  io::write_bvh(out, clip);
  CHECK(relative_fk_error(clip, io::read_bvh(out)) < 1e-4);
  // The mirror pairs of a CMU skeleton come from its names.
  const auto pairs = mirror_pairs(clip.skeleton);
  CHECK(pairs[clip.skeleton.require("LeftHand")] == clip.skeleton.require("RightHand"));
  CHECK(pairs[clip.skeleton.require("LHipJoint")] == clip.skeleton.require("RHipJoint"));
}

TEST_CASE("Bandai-Namco: 20 clips load (6 channels per joint) and one round trips", "[bvh]") {
  const auto data = test::shared_data();
  if (!ude2::test::have_input(!data.empty(), "../shared/data")) return;
  const auto files = bandai_files(data);
  REQUIRE(files.size() == 1050);
  for (size_t i = 0; i < 20; ++i) {
    const auto& f = files[i * 50];
    INFO(f);
    const auto clip = io::read_bvh(f);
    CHECK_NOTHROW(clip.validate(f));
    CHECK(clip.fps == 30);
    CHECK(clip.num_frames() > 0);
    CHECK(clip.skeleton.metres_per_unit == 0.01);
    CHECK(clip.skeleton.num_joints() == 27);  // 22 joints + 5 End Sites
    CHECK(clip.skeleton.joints[1] == "Hips");
    // The Hips' position channels move (the root joint_Root stays at the origin).
    CHECK(clip.joint_offsets.defined());
  }
  test::TempDir dir("bvh-bandai");
  const auto clip = io::read_bvh(files[0]);
  const auto out = dir.file("bandai.bvh");
  io::write_bvh(out, clip);
  const auto back = io::read_bvh(out);
  CHECK(relative_fk_error(clip, back) < 1e-4);
  CHECK(back.joint_offsets.defined());
}

TEST_CASE("Bandai-Namco: the conversion equals the BVH definition computed joint by joint with tensor ops", "[bvh]") {
  const auto data = test::shared_data();
  if (!ude2::test::have_input(!data.empty(), "../shared/data")) return;
  // Two clips of different lengths and contents.
  for (const auto* name : {"dataset-2_walk_normal_001.bvh", "dataset-2_raise-up-both-hands_active_002.bvh"}) {
    const std::string path = data + "/bandai-namco-2/data/" + name;
    INFO(path);
    const auto raw = io::read_bvh_data(path);
    const auto clip = io::read_bvh(path);
    const int64_t t = raw.num_frames, c = raw.num_channels(), nj = clip.skeleton.num_joints();
    REQUIRE(nj == static_cast<int64_t>(raw.joints.size()));
    const auto frames = torch::tensor(raw.frames, torch::kDouble).view({t, c});
    const auto starts = raw.channel_starts();
    // Each joint's local rotation as the product of one elementary rotation per channel, in file order; its
    // offset and the root's translation straight from the position channels.
    std::vector<torch::Tensor> local(nj), offset(nj);
    torch::Tensor root;
    for (int64_t j = 0; j < nj; ++j) {
      const auto& bj = raw.joints[j];
      torch::Tensor r = torch::eye(3, torch::kDouble).expand({t, 3, 3});
      torch::Tensor off =
          torch::tensor(std::vector<double>(bj.offset.begin(), bj.offset.end()), torch::kDouble).expand({t, 3}).clone();
      for (size_t k = 0; k < bj.channels.size(); ++k) {
        const auto ch = static_cast<int>(bj.channels[k]);
        const auto v = frames.select(1, starts[j] + static_cast<int64_t>(k));
        if (ch < 3) {
          if (j == 0) off.select(1, ch).add_(v);
          else off.select(1, ch).copy_(v);
          continue;
        }
        const auto a = v * (kPi / 180.0);
        const auto cs = a.cos(), sn = a.sin(), one = torch::ones_like(a), zero = torch::zeros_like(a);
        std::vector<torch::Tensor> e;
        if (ch == 3) e = {one, zero, zero, zero, cs, -sn, zero, sn, cs};
        else if (ch == 4) e = {cs, zero, sn, zero, one, zero, -sn, zero, cs};
        else e = {cs, -sn, zero, sn, cs, zero, zero, zero, one};
        r = r.matmul(torch::stack(e, 1).view({t, 3, 3}));
      }
      local[j] = r;
      offset[j] = off;
      if (j == 0) root = off;
    }
    // Rotations: the clip's axis-angles give the same matrices, and equal the tensor conversion's axis-angles.
    const auto rot_ref = torch::stack(local, 1);  // [T, J, 3, 3]
    CHECK(max_abs(axis_angle_to_matrix(clip.rotations.to(torch::kDouble)), rot_ref) < 1e-5);
    const auto aa_ref = matrix_to_axis_angle(rot_ref.clone().requires_grad_(true)).detach();  // the tensor ops
    CHECK(max_abs(clip.rotations, aa_ref) < 1e-5);
    CHECK(max_abs(clip.root_translation, root) < 1e-4);  // centimetres in float32
    REQUIRE(clip.joint_offsets.defined());
    CHECK(max_abs(clip.joint_offsets.select(1, 0), clip.skeleton.offsets[0].expand({t, 3})) == 0);
    CHECK(max_abs(clip.joint_offsets.narrow(1, 1, nj - 1), torch::stack(offset, 1).narrow(1, 1, nj - 1)) < 1e-4);
    // FK joint by joint: global rotation = parent's * local, position = parent's + parent's rotation * offset.
    std::vector<torch::Tensor> grot(nj), gpos(nj);
    for (int64_t j = 0; j < nj; ++j) {
      const int64_t p = raw.joints[j].parent;
      if (p < 0) {
        grot[j] = local[j];
        gpos[j] = root;
      } else {
        grot[j] = grot[p].matmul(local[j]);
        gpos[j] = gpos[p] + grot[p].matmul(offset[j].unsqueeze(-1)).squeeze(-1);
      }
    }
    const auto pos_ref = torch::stack(gpos, 1);
    const double size = (pos_ref.amax({0, 1}) - pos_ref.amin({0, 1})).max().item<double>();
    CHECK(max_abs(joint_positions(clip), pos_ref) / size < 1e-6);
  }
}

TEST_CASE("Bandai-Namco: all 1050 clips load", "[bvh]") {
  const auto data = test::shared_data();
  if (!ude2::test::have_input(!data.empty(), "../shared/data")) return;
  const auto start = std::chrono::steady_clock::now();
  int64_t frames = 0, loaded = 0;
  for (const auto& f : bandai_files(data)) {
    const auto clip = io::read_bvh(f);
    frames += clip.num_frames();
    loaded += clip.fps == 30 && clip.skeleton.num_joints() == 27 ? 1 : 0;
  }
  CHECK(loaded == 1050);
  CHECK(frames > 0);
  // Speed is the benchmark's business (ude2-bench-bvh); a timed assertion fails under the sanitizers (71 s).
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  WARN("1050 clips in " << secs << " s");
}

TEST_CASE("joints nested deeper than 256 levels are an error naming the line, not a stack overflow", "[bvh][errors]") {
  test::TempDir dir("bvh-deep");
  const auto write = [&](const std::string& name, int depth) {
    std::string s =
        "HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n";
    for (int i = 0; i < depth; ++i)
      s += "JOINT j" + std::to_string(i) + "\n{\nOFFSET 0 1 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n";
    s += "End Site\n{\nOFFSET 0 1 0\n}\n";
    for (int i = 0; i < depth; ++i) s += "}\n";
    s += "}\nMOTION\nFrames: 1\nFrame Time: 0.033333\n";
    for (int i = 0; i < 6 + 3 * depth; ++i) s += "0 ";
    return dir.write(name, s + "\n");
  };
  // 20,000 levels crashed (exit 139); 256 levels below the root (255 joints and the End Site) still load.
  const std::string deep = write("deep.bvh", 20000);
  CHECK(test::error_of([&] { io::read_bvh_data(deep); }) ==
        deep + ":1031: joint 'j256' is nested deeper than 256 levels");
  CHECK(io::read_bvh_data(write("ok.bvh", 255)).joints.size() == 257);  // root, 255 joints, the End Site
}

TEST_CASE("Frames: counts that the file cannot hold are errors naming the line, before any allocation",
          "[bvh][errors]") {
  test::TempDir dir("bvh-frames");
  const auto with_frames = [&](const std::string& frames, const std::string& lines) {
    const std::string text = "HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition "
                             "Zrotation Xrotation Yrotation\nEnd Site\n{\nOFFSET 0 1 0\n}\n}\nMOTION\nFrames: " +
                             frames + "\nFrame Time: 0.033333\n" + lines;
    const std::string path = dir.write("f.bvh", text);
    return test::error_of([&] { io::read_bvh_data(path); });
  };
  const std::string frame = "0 0 0 0 0 0\n";
  CHECK_THAT(with_frames("1", frame), Contains("(no error)"));
  // Was a bad_alloc (exit 1), a float-to-int overflow, and an internal error in every reader of the clip.
  CHECK_THAT(with_frames("1e12", frame), Contains("f.bvh:12: Frames: 1e+12, but the remaining 12 bytes hold at most 2 "
                                                  "frames of 6 channels"));
  CHECK_THAT(with_frames("1e300", frame), Contains("f.bvh:12: Frames: 1e+300, expected a whole number from 0 to 1e15"));
  CHECK_THAT(with_frames("0", ""), Contains("f.bvh:12: Frames: 0, expected at least one frame of motion"));
  CHECK_THAT(with_frames("-2", frame), Contains("Frames: -2, expected a whole number"));
}

namespace {

// Largest difference of the local rotation matrices of two clips, joints matched by name.
double rotation_error(const MotionClip& a, const MotionClip& b) {
  std::vector<int64_t> idx;
  for (const auto& n : a.skeleton.joints) idx.push_back(b.skeleton.require(n));
  const auto ra = axis_angle_to_matrix(a.rotations.to(torch::kDouble));
  const auto rb = axis_angle_to_matrix(b.rotations.to(torch::kDouble).index_select(1, torch::tensor(idx)));
  return max_abs(ra, rb);
}

// A synthetic-world clip (SMPL-X joints, metres) whose root OFFSET is not zero, so that a reader that adds the
// root's OFFSET to its position channels shows.
MotionClip synthetic_clip_with_root_offset() {
  synth::Primitive walk, wave;
  walk.action = synth::Action::walk;
  walk.direction = synth::Direction::forward;
  wave.action = synth::Action::wave;
  wave.side = synth::Side::left;
  auto clip = synth::generate_motion({walk, wave}, 11).clip;
  clip.skeleton.offsets = clip.skeleton.offsets.clone();
  clip.skeleton.offsets[0] = torch::tensor({0.05f, 0.9f, -0.02f});
  return clip;
}

// `data` with each joint's channels as `order` lists them (a reordering, or a subset: a dropped channel's values
// are dropped from every frame); the frame columns follow.
io::BvhData with_channels(const io::BvhData& data,
                          const std::function<std::vector<io::BvhChannel>(const io::BvhJoint&, size_t)>& order) {
  io::BvhData out = data;
  const auto starts = data.channel_starts();
  std::vector<int64_t> columns;
  for (size_t j = 0; j < data.joints.size(); ++j) {
    if (data.joints[j].end_site) continue;
    out.joints[j].channels = order(data.joints[j], j);
    for (auto c : out.joints[j].channels) {
      const auto& old = data.joints[j].channels;
      columns.push_back(starts[j] + (std::find(old.begin(), old.end(), c) - old.begin()));
    }
  }
  out.frames.clear();
  const int64_t width = data.num_channels();
  for (int64_t f = 0; f < data.num_frames; ++f)
    for (auto c : columns) out.frames.push_back(data.frames[f * width + c]);
  return out;
}

std::string replace_all(std::string s, const std::string& from, const std::string& to) {
  for (size_t at = s.find(from); at != std::string::npos; at = s.find(from, at + to.size()))
    s.replace(at, from.size(), to);
  return s;
}

#ifdef UDE2_HAVE_ASSIMP
// What assimp's BVH importer makes of a file: every node's global position at every frame, its aiAnimation's
// position and rotation keys evaluated per frame (a node without a channel keeps its transformation) and the node
// transforms composed from the root; `error` is assimp's message when it refuses the file.
struct AssimpMotion {
  std::string error;
  int64_t frames = 0;
  double ticks_per_second = 0;
  std::map<std::string, std::vector<std::array<double, 3>>> positions;  // node name -> frame -> xyz
};

AssimpMotion assimp_motion(const std::string& path) {
  AssimpMotion m;
  Assimp::Importer importer;  // one per file: assimp 5.2's BVH loader keeps a reused importer's previous skeleton
  const aiScene* scene = importer.ReadFile(path, 0);
  if (!scene || scene->mNumAnimations == 0) {
    m.error = importer.GetErrorString();
    if (m.error.empty()) m.error = "no animation";
    return m;
  }
  const aiAnimation* anim = scene->mAnimations[0];
  std::map<std::string, const aiNodeAnim*> channels;
  for (unsigned c = 0; c < anim->mNumChannels; ++c)
    channels[anim->mChannels[c]->mNodeName.C_Str()] = anim->mChannels[c];
  m.frames = std::llround(anim->mDuration) + 1;
  m.ticks_per_second = anim->mTicksPerSecond;
  // The nodes parents first, each with its parent's slot and its animation channel (or none).
  struct Slot {
    const aiNode* node;
    int64_t parent;
    const aiNodeAnim* channel;
    std::vector<std::array<double, 3>>* out;
  };
  std::vector<Slot> slots;
  std::vector<std::pair<const aiNode*, int64_t>> stack{{scene->mRootNode, -1}};
  while (!stack.empty()) {
    const auto [node, parent] = stack.back();
    stack.pop_back();
    const auto it = channels.find(node->mName.C_Str());
    slots.push_back({node, parent, it == channels.end() ? nullptr : it->second, &m.positions[node->mName.C_Str()]});
    for (unsigned c = 0; c < node->mNumChildren; ++c)
      stack.emplace_back(node->mChildren[c], static_cast<int64_t>(slots.size()) - 1);
  }
  // The key at `frame` (a track of one key holds still); assimp keys BVH frame k at time k.
  const auto key_at = [](const auto* keys, unsigned n, int64_t frame) -> const auto& {
    if (frame < n && std::llround(keys[frame].mTime) == frame) return keys[frame];
    for (unsigned k = 0; k < n; ++k)
      if (std::llround(keys[k].mTime) == frame) return keys[k];
    return keys[n - 1];
  };
  std::vector<aiMatrix4x4> global(slots.size());
  for (int64_t f = 0; f < m.frames; ++f) {
    for (size_t k = 0; k < slots.size(); ++k) {
      const auto& s = slots[k];
      aiMatrix4x4 local = s.node->mTransformation;
      if (s.channel)
        local = aiMatrix4x4(aiVector3D(1, 1, 1),
                            key_at(s.channel->mRotationKeys, s.channel->mNumRotationKeys, f).mValue,
                            key_at(s.channel->mPositionKeys, s.channel->mNumPositionKeys, f).mValue);
      global[k] = s.parent < 0 ? local : global[s.parent] * local;
      s.out->push_back({global[k].a4, global[k].b4, global[k].c4});
    }
  }
  return m;
}

// Largest coordinate difference between assimp's global joint positions for `path` and ude2's FK of `clip`,
// relative to the clip's body height (the body's largest extent along an axis in any frame). Joints by name; an
// End Site "<parent>_end" is assimp's "EndSite_<parent>".
double assimp_vs_fk(const std::string& path, const MotionClip& clip) {
  const auto m = assimp_motion(path);
  INFO(path << ": " << m.error);
  REQUIRE(m.error.empty());
  REQUIRE(m.frames == clip.num_frames());
  CHECK(m.ticks_per_second == Approx(clip.fps).epsilon(1e-5));
  const auto fk = joint_positions(clip).to(torch::kDouble).contiguous();
  const double height = (fk.amax(1) - fk.amin(1)).max().item<double>();  // the body's largest extent in any frame
  const double* p = fk.data_ptr<double>();
  const int64_t nj = clip.skeleton.num_joints();
  double worst = 0;
  for (int64_t j = 0; j < nj; ++j) {
    const auto& name = clip.skeleton.joints[j];
    std::string node = name;
    if (clip.skeleton.is_end_site(j)) node = "EndSite_" + clip.skeleton.joints[clip.skeleton.parents[j]];
    const auto it = m.positions.find(node);
    INFO("joint " << name << " (assimp node " << node << ")");
    REQUIRE(it != m.positions.end());
    for (int64_t f = 0; f < clip.num_frames(); ++f)
      for (int a = 0; a < 3; ++a) worst = std::max(worst, std::abs(it->second[f][a] - p[(f * nj + j) * 3 + a]));
  }
  return worst / height;
}
#endif

}  // namespace

TEST_CASE("BVH variants that assimp and Blender read load as the canonical file", "[io][bvh]") {
  test::TempDir dir("bvh-variants");
  const auto clip = synthetic_clip_with_root_offset();
  io::write_bvh(dir.file("canonical.bvh"), clip);
  const std::string text = fs::read_file(dir.file("canonical.bvh"));
  const auto canonical = io::read_bvh(dir.file("canonical.bvh"));
  const auto data = io::parse_bvh(text, "canonical.bvh");
  const std::string frame_time =
      text.substr(text.find("Frame Time:"), text.find('\n', text.find("Frame Time:")) - text.find("Frame Time:"));
  const std::string time_value = frame_time.substr(std::string("Frame Time: ").size());
  const std::string frames_line = "Frames: " + std::to_string(clip.num_frames());

  struct Variant {
    std::string name, text;
    bool assimp;  // whether assimp 5.2's importer takes it (checked below when built with assimp)
  };
  std::vector<Variant> variants;
  variants.push_back({"crlf", replace_all(text, "\n", "\r\n"), true});
  variants.push_back({"cr", replace_all(text, "\n", "\r"), true});
  variants.push_back({"tabs", replace_all(text, " ", "\t"), true});
  variants.push_back({"spaces", replace_all(text, "\t", "    "), true});
  {
    std::string mixed, line;
    std::stringstream lines(text);
    for (int k = 0; std::getline(lines, line); ++k)
      mixed += (k % 2 ? replace_all(line, " ", " \t ") : replace_all(line, "\t", "  ")) + "\n";
    variants.push_back({"mixed", mixed, true});
  }
  variants.push_back({"no_final_newline", text.substr(0, text.size() - 1), true});
  {
    // "ROOT pelvis {" and "JOINT left_hip {": each block's brace on its name's line.
    std::vector<std::string> out;
    std::string line;
    std::stringstream lines(text);
    while (std::getline(lines, line)) {
      const bool brace = line.find_first_not_of('\t') != std::string::npos &&
                         line.substr(line.find_first_not_of('\t')) == "{";
      const bool named = !out.empty() && (out.back().find("ROOT ") != std::string::npos ||
                                          out.back().find("JOINT ") != std::string::npos);
      if (brace && named) out.back() += " {";
      else out.push_back(line);
    }
    std::string joined;
    for (const auto& l : out) joined += l + "\n";
    REQUIRE(joined.find("ROOT pelvis {\n") != std::string::npos);
    variants.push_back({"brace_on_name_line", joined, true});
  }
  variants.push_back({"frame_time_glued", replace_all(text, frame_time, "Frame Time:" + time_value), false});
  variants.push_back({"frame_time_spaced", replace_all(text, frame_time, "Frame   Time:   " + time_value + "  "),
                      true});
  variants.push_back({"frame_time_tabs", replace_all(text, frame_time, "Frame\tTime:\t" + time_value), true});
  variants.push_back({"frames_glued", replace_all(text, frames_line, "Frames:" + std::to_string(clip.num_frames())),
                      false});
  const auto is_position = [](io::BvhChannel c) { return static_cast<int>(c) < 3; };
  // Rotations before positions, and positions between rotations, on every joint with both.
  const auto rotations_first = [&](const io::BvhJoint& j, size_t) {
    std::vector<io::BvhChannel> c;
    for (auto ch : j.channels)
      if (!is_position(ch)) c.push_back(ch);
    for (auto ch : j.channels)
      if (is_position(ch)) c.push_back(ch);
    return c;
  };
  variants.push_back({"rotations_first", io::format_bvh(with_channels(data, rotations_first)), true});
  variants.push_back({"interleaved",
                      io::format_bvh(with_channels(data,
                                                   [&](const io::BvhJoint& j, size_t) {
                                                     if (j.channels.size() != 6) return j.channels;
                                                     return std::vector<io::BvhChannel>{j.channels[3], j.channels[0],
                                                                                        j.channels[4], j.channels[1],
                                                                                        j.channels[5], j.channels[2]};
                                                   })),
                      true});
  // Other rotation orders (the same rotations as other Euler angles), XYZ with the positions after them.
  for (const char* order : {"XYZ", "YZX", "ZYX", "XZY"}) {
    io::BvhWriteOptions w;
    w.rotation_order = order;
    auto d = io::clip_to_bvh(clip, w);
    if (std::string(order) == "XYZ") d = with_channels(d, rotations_first);
    variants.push_back({std::string("order_") + order, io::format_bvh(d), true});
  }

  const auto fk_error = [](const MotionClip& a, const MotionClip& b) {
    auto pa = joint_positions(a);
    auto pb = positions_by_name(b, a.skeleton.joints);
    const double size = (std::get<0>(pa.amax(1).max(0)) - std::get<0>(pa.amin(1).min(0))).max().item<double>();
    return max_abs(pa, pb) / size;
  };
  for (const auto& v : variants) {
    INFO(v.name);
    const std::string path = dir.write(v.name + ".bvh", v.text);
    const auto got = io::read_bvh(path);
    CHECK(got.num_frames() == canonical.num_frames());
    CHECK(got.fps == canonical.fps);
    CHECK(fk_error(canonical, got) < 1e-5);
    CHECK(rotation_error(canonical, got) < 1e-5);
    CHECK(max_abs(got.root_translation, canonical.root_translation) < 1e-5);
#ifdef UDE2_HAVE_ASSIMP
    const auto m = assimp_motion(path);
    INFO("assimp: " << (m.error.empty() ? "loads" : m.error));
    CHECK(m.error.empty() == v.assimp);
#endif
  }
#ifndef UDE2_HAVE_ASSIMP
  WARN("what assimp accepts of each variant is not checked: built without assimp (libassimp-dev)");
#endif

  // Rotation-only joints, the root included: a root that never moves from its OFFSET needs no position channels.
  auto still = clip;
  still.root_translation = still.skeleton.offsets[0].expand({clip.num_frames(), 3}).clone();
  io::write_bvh(dir.file("still.bvh"), still);
  const auto still_data = io::read_bvh_data(dir.file("still.bvh"));
  REQUIRE(still_data.joints[0].channels.size() == 6);
  const auto rotation_only = with_channels(still_data, [&](const io::BvhJoint& j, size_t) {
    std::vector<io::BvhChannel> c;
    for (auto ch : j.channels)
      if (!is_position(ch)) c.push_back(ch);
    return c;
  });
  const std::string path = dir.file("rotation_only.bvh");
  io::write_bvh_data(path, rotation_only);
  const auto got = io::read_bvh(path);
  CHECK(io::read_bvh_data(path).joints[0].channels.size() == 3);
  CHECK(fk_error(io::read_bvh(dir.file("still.bvh")), got) < 1e-5);
  CHECK(rotation_error(io::read_bvh(dir.file("still.bvh")), got) < 1e-5);
#ifdef UDE2_HAVE_ASSIMP
  CHECK(assimp_vs_fk(path, got) < 1e-4);
#endif

  // End Sites: the brace on the "End Site" line (assimp takes it), a name after "End Site" (assimp refuses it).
  const auto small = io::read_bvh(dir.write("small.bvh", join(small_lines())));
  for (const auto& [name, end_site, assimp] : std::vector<std::tuple<std::string, std::string, bool>>{
           {"end_site_brace", "\t\tEnd Site {", true}, {"end_site_named", "\t\tEnd Site tip", false}}) {
    INFO(name);
    auto lines = small_lines();
    lines[9] = end_site;
    if (end_site.back() == '{') lines.erase(lines.begin() + 10);
    const std::string p = dir.write(name + ".bvh", join(lines));
    const auto c = io::read_bvh(p);
    CHECK(c.skeleton.joints == small.skeleton.joints);
    CHECK(c.skeleton.is_end_site(2));
    CHECK(fk_error(small, c) < 1e-6);
#ifdef UDE2_HAVE_ASSIMP
    CHECK(assimp_motion(p).error.empty() == assimp);
#endif
  }
}

TEST_CASE("BVH variants the clients disagree on are one-line errors naming the file, the line and what was expected",
          "[io][bvh][errors]") {
  test::TempDir dir("bvh-variant-errors");
  auto lines = small_lines();
  // A frame over two lines: assimp reads values as a stream of words, Blender's reader one frame per line.
  auto split = lines;
  split[19] = "10 0 0 90 0";
  split.push_back("0 90 0 0");
  auto p = dir.write("split.bvh", join(split));
  CHECK(test::error_of([&] { io::read_bvh(p); }) == p + ":20: frame 2 has 5 values, expected 9");
  // Lower-case channel names: Blender lower-cases them, assimp refuses them.
  auto lower = lines;
  lower[8] = "\t\tCHANNELS 3 xrotation Yrotation Zrotation";
  p = dir.write("lower.bvh", join(lower));
  CHECK(test::error_of([&] { io::read_bvh(p); }) ==
        p + ":9: unknown channel 'xrotation' in joint 'Chest', expected one of Xposition Yposition Zposition "
            "Xrotation Yrotation Zrotation");
  auto glued = lines;
  glued[17] = "Frame Time:fast";
  p = dir.write("glued.bvh", join(glued));
  CHECK(test::error_of([&] { io::read_bvh(p); }) == p + ":18: Frame Time is 'fast', expected a number");
  glued[17] = "Frame Times: 0.5";
  p = dir.write("glued2.bvh", join(glued));
  CHECK(test::error_of([&] { io::read_bvh(p); }) == p + ":18: found 'Times:' after 'Frame', expected 'Time:'");
}

TEST_CASE("assimp reads ude2's BVH as ude2 does: global joint positions to 1e-4 of the body height", "[io][bvh]") {
#ifndef UDE2_HAVE_ASSIMP
  // scripts/setup.sh installs libassimp-dev: a build without it has no comparison point.
  test::have_input(false, "assimp (libassimp-dev; CMake found none)");
#else
  test::TempDir dir("bvh-assimp");
  // A synthetic-world clip with a root OFFSET, as ude2 writes it.
  const auto clip = synthetic_clip_with_root_offset();
  io::write_bvh(dir.file("synthetic.bvh"), clip);
  const double synthetic = assimp_vs_fk(dir.file("synthetic.bvh"), clip);
  WARN("assimp vs ude2 FK, synthetic-world clip written by ude2: max error " << synthetic << " of the body height");
  CHECK(synthetic < 1e-4);
  CHECK(assimp_vs_fk(dir.file("synthetic.bvh"), io::read_bvh(dir.file("synthetic.bvh"))) < 1e-4);
  // The hand-written file (root OFFSET 1 2 3 with position channels, an End Site) and ude2's rewrite of it.
  const auto small = dir.write("small.bvh", join(small_lines()));
  CHECK(assimp_vs_fk(small, io::read_bvh(small)) < 1e-6);
  io::write_bvh(dir.file("small_out.bvh"), io::read_bvh(small));
  CHECK(assimp_vs_fk(dir.file("small_out.bvh"), io::read_bvh(small)) < 1e-6);

  const auto data = test::shared_data();
  if (!ude2::test::have_input(!data.empty(), "../shared/data")) return;
  // Real clips: Bandai-Namco (6 channels on every joint, the Hips walking in their position channels) and CMU
  // (root 6, others 3, CMU units): the original file and ude2's output of it.
  for (const auto& original : {bandai_files(data).front(), data + "/bvh/01_01.bvh"}) {
    const auto read = io::read_bvh(original);
    const double in = assimp_vs_fk(original, read);
    const std::string out = dir.file(stdfs::path(original).filename().string());
    io::write_bvh(out, read);
    const double rewritten = assimp_vs_fk(out, read);
    WARN("assimp vs ude2 FK, " << original << ": max error " << in << " of the body height as read, " << rewritten
                               << " as ude2 writes it");
    CHECK(in < 1e-4);
    CHECK(rewritten < 1e-4);
  }
#endif
}

TEST_CASE("BvhStreamWriter: chunks make the file write_bvh makes of them joined; unfinished, no file", "[io][bvh]") {
  test::TempDir dir("bvh-stream");
  const auto clip = synthetic_clip_with_root_offset();
  const int64_t t = clip.num_frames();
  REQUIRE(t >= 6);
  io::write_bvh(dir.file("whole.bvh"), clip);
  {
    io::BvhStreamWriter w(dir.file("streamed.bvh"));
    for (const auto& [b, e] : {std::pair<int64_t, int64_t>{0, 2}, {2, t - 1}, {t - 1, t}}) w.write(slice(clip, b, e));
    CHECK_FALSE(stdfs::exists(dir.file("streamed.bvh")));  // nothing in place until the stream ends
    CHECK(w.frames() == t);
    w.close();
  }
  CHECK(fs::read_file(dir.file("streamed.bvh")) == fs::read_file(dir.file("whole.bvh")));
  // A stream that never closes (an error, an exception): an existing file stays as it was, no side file is left.
  fs::write_file_atomic(dir.file("kept.bvh"), "before\n");
  {
    io::BvhStreamWriter w(dir.file("kept.bvh"));
    w.write(slice(clip, 0, 3));
  }
  CHECK(fs::read_file(dir.file("kept.bvh")) == "before\n");
  for (const auto& e : stdfs::directory_iterator(dir.path()))
    CHECK(e.path().filename().string().find(".frames-") == std::string::npos);
}
