// The figure renderer, the mp4 writer (read back through FFmpeg, as ffprobe would) and `ude2-data render`.
#include <catch2/catch.hpp>

#include <cairo.h>

#include <unistd.h>

#include <cmath>
#include <cstring>
#include <filesystem>

#include <torch/torch.h>

#include "core/fs.h"
#include "helpers.h"
#include "io/audio.h"
#include "io/bvh.h"
#include "motion/skeleton.h"
#include "render/scene.h"
#include "render/video.h"

using namespace ude2;
using Catch::Matchers::Contains;

namespace {

// A clip of the SMPL-X skeleton walking along +x at 1 m/s with swinging arms, standing on y = 0.
MotionClip walking(double seconds, double fps = 30) {
  MotionClip c;
  c.skeleton = smplx55();
  c.fps = fps;
  const int64_t t = std::llround(seconds * fps), j = c.skeleton.num_joints();
  c.rotations = torch::zeros({t, j, 3});
  c.root_translation = torch::zeros({t, 3});
  const auto time = torch::arange(t).to(torch::kFloat) / static_cast<float>(fps);
  c.root_translation.select(1, 0).copy_(time);
  c.root_translation.select(1, 1).fill_(static_cast<float>(standing_height(c.skeleton)));
  c.rotations.select(1, c.skeleton.require("left_shoulder")).select(1, 0).copy_(0.6 * torch::sin(6 * time));
  c.rotations.select(1, c.skeleton.require("right_shoulder")).select(1, 0).copy_(-0.6 * torch::sin(6 * time));
  return c;
}

// Pixels of an RGB24 surface whose colour is close to (r, g, b) in 0-255.
int64_t count_near(cairo_surface_t* s, int r, int g, int b, int tolerance) {
  cairo_surface_flush(s);
  const unsigned char* data = cairo_image_surface_get_data(s);
  const int w = cairo_image_surface_get_width(s), h = cairo_image_surface_get_height(s),
            stride = cairo_image_surface_get_stride(s);
  int64_t n = 0;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const unsigned char* p = data + y * stride + x * 4;  // B, G, R, x
      if (std::abs(p[2] - r) <= tolerance && std::abs(p[1] - g) <= tolerance && std::abs(p[0] - b) <= tolerance) ++n;
    }
  return n;
}

}  // namespace

TEST_CASE("render: the figure is drawn where the camera sees it, limbs in their side's colours, the camera follows",
          "[render]") {
  const auto clip = walking(2.0);
  const render::Actor figure(clip);
  CHECK(figure.num_frames() == 60);
  CHECK(figure.height() == Approx(1.6).margin(0.25));  // SMPL-X's rest body
  // The look-at point follows the root along x (smoothed both ways: no lag in the middle) at half the height.
  CHECK(figure.look_at(30)[0] == Approx(1.0).margin(0.05));
  CHECK(figure.look_at(30)[1] == Approx(0.5 * figure.height()));
  cairo_surface_t* s = cairo_image_surface_create(CAIRO_FORMAT_RGB24, 320, 240);
  cairo_t* cr = cairo_create(s);
  figure.draw(cr, 30, 0, 0, 320, 240);
  // Left limbs are blue (0.30, 0.50, 0.86) and right ones red (0.86, 0.36, 0.30), shaded between 0.5x and 1.25x:
  // both sides cover some hundreds of pixels of a 320 x 240 frame.
  int64_t blue = 0, red = 0;
  for (double k : {0.6, 0.75, 0.9, 1.0}) {
    blue += count_near(s, static_cast<int>(0.30 * 255 * k), static_cast<int>(0.50 * 255 * k),
                       static_cast<int>(0.86 * 255 * k), 12);
    red += count_near(s, static_cast<int>(0.86 * 255 * k), static_cast<int>(0.36 * 255 * k),
                      static_cast<int>(0.30 * 255 * k), 12);
  }
  CHECK(blue > 200);
  CHECK(red > 200);
  // A frame past the end is the last frame.
  cairo_surface_t* last = cairo_image_surface_create(CAIRO_FORMAT_RGB24, 320, 240);
  cairo_t* cr_last = cairo_create(last);
  figure.draw(cr_last, 59, 0, 0, 320, 240);
  cairo_t* cr_past = cairo_create(s);
  figure.draw(cr_past, 500, 0, 0, 320, 240);
  cairo_surface_flush(s);
  cairo_surface_flush(last);
  CHECK(std::memcmp(cairo_image_surface_get_data(s), cairo_image_surface_get_data(last),
                    static_cast<size_t>(cairo_image_surface_get_stride(s)) * 240) == 0);
  for (auto* c : {cr, cr_last, cr_past}) cairo_destroy(c);
  cairo_surface_destroy(s);
  cairo_surface_destroy(last);

  MotionClip empty = clip;
  empty.rotations = clip.rotations.slice(0, 0, 0);
  empty.root_translation = clip.root_translation.slice(0, 0, 0);
  CHECK_THAT(test::error_of([&] { render::Actor f(empty); }), Contains("cannot draw an empty clip"));
}

TEST_CASE("render: an mp4 holds one H.264 stream at the clip's rate and one AAC stream of the same duration",
          "[render]") {
  test::TempDir dir("render_mp4");
  const auto clip = walking(2.0);
  // 1.5 s of a 440 Hz tone: padded with silence to the video's 2 s.
  const auto tone = torch::sin(torch::arange(24000).to(torch::kFloat) * (2 * M_PI * 440 / 16000)) * 0.3;
  render::VideoOptions o;
  o.width = 320;
  o.height = 240;
  const auto stats =
      render::write_video({{clip, "GT", "a person walks forward"}}, dir.file("walk.mp4"), tone, 16000, o);
  CHECK(stats.frames == 60);
  CHECK(stats.audio);
  CHECK(stats.duration == Approx(2.0));
  const auto p = render::probe_video(dir.file("walk.mp4"));
  CHECK(p.video_streams == 1);
  CHECK(p.audio_streams == 1);
  CHECK(p.video_codec == "h264");
  CHECK(p.audio_codec == "aac");
  CHECK(p.width == 320);
  CHECK(p.height == 240);
  CHECK(p.fps == Approx(30));
  CHECK(p.video_frames == 60);
  CHECK(p.video_duration == Approx(2.0).margin(1e-6));
  CHECK(std::abs(p.audio_duration - p.video_duration) <= 1.0 / 30);  // within one frame
  CHECK(p.audio_rate == 16000);
  CHECK_FALSE(fs::exists(dir.file("walk.mp4.tmp-" + std::to_string(::getpid()))));

  // Side by side: the longer clip sets the duration; no audio, no audio stream; another frame rate is kept.
  const auto cmp = render::write_video({{clip, "A", ""}, {walking(3.0, 20), "B", ""}}, dir.file("cmp.mp4"), "", o);
  CHECK(cmp.frames == 90);
  const auto q = render::probe_video(dir.file("cmp.mp4"));
  CHECK(q.width == 640);
  CHECK(q.audio_streams == 0);
  CHECK(q.video_duration == Approx(3.0).margin(1e-6));

  // Audio from a file, decoded at 44.1 kHz.
  io::write_wav(dir.file("tone.wav"), tone, 16000);
  render::write_video({{clip, "", ""}}, dir.file("file.mp4"), dir.file("tone.wav"), o);
  CHECK(render::probe_video(dir.file("file.mp4")).audio_rate == 44100);
}

TEST_CASE("render: bad options, no clips and unwritable paths are one-line errors that leave no file", "[render]") {
  test::TempDir dir("render_errors");
  const auto clip = walking(0.5);
  render::VideoOptions o;
  o.width = 321;
  CHECK_THAT(test::error_of([&] { render::validate(o); }), Contains("video size 321x480: expected even sizes"));
  o.width = 320;
  o.crf = 60;
  CHECK_THAT(test::error_of([&] { render::validate(o); }), Contains("video crf 60: expected 0-51"));
  o.crf = 20;
  o.preset = "warp";
  CHECK_THAT(test::error_of([&] { render::validate(o); }), Contains("video preset 'warp'"));
  o.preset = "veryfast";
  CHECK_THAT(test::error_of([&] { render::write_video({}, dir.file("a.mp4"), "", o); }),
             Contains("a.mp4: a video needs at least one clip"));
  CHECK_THAT(test::error_of([&] {
               render::write_video({{clip, "", ""}}, "/proc/nope/a.mp4", "", o);
             }),
             Contains("/proc/nope"));
  CHECK_THAT(test::error_of([&] {
               render::write_video({{clip, "", ""}}, dir.file("b.mp4"), dir.file("none.wav"), o);
             }),
             Contains("none.wav"));
  CHECK_FALSE(fs::exists(dir.file("a.mp4")));
  CHECK_FALSE(fs::exists(dir.file("b.mp4")));
  CHECK(std::distance(std::filesystem::directory_iterator(dir.path()), std::filesystem::directory_iterator()) == 0);
  CHECK_THAT(test::error_of([&] { render::probe_video(dir.file("none.mp4")); }), Contains("not a readable video"));
  CHECK_THAT(test::error_of([&] { render::write_strip(clip, dir.file("s.png"), 0); }), Contains("frames = 0"));
}

TEST_CASE("render: the pose strip spans the whole clip", "[render]") {
  test::TempDir dir("render_strip");
  render::write_strip(walking(4.0), dir.file("walk.png"), 5, "a person walks");
  cairo_surface_t* s = cairo_image_surface_create_from_png(dir.file("walk.png").c_str());
  REQUIRE(cairo_surface_status(s) == CAIRO_STATUS_SUCCESS);
  CHECK(cairo_image_surface_get_width(s) == 5 * 200);
  CHECK(cairo_image_surface_get_height(s) == 300);
  cairo_surface_destroy(s);
}

TEST_CASE("ude2-data render: BVH and npz to mp4 and png, side by side with audio; bad input exits 2", "[render]") {
  test::TempDir dir("data_render");
  io::write_bvh(dir.file("a.bvh"), walking(1.0));
  io::write_bvh(dir.file("b.bvh"), walking(2.0));
  const auto tone = torch::sin(torch::arange(32000).to(torch::kFloat) * 0.1) * 0.2;
  io::write_wav(dir.file("tone.wav"), tone, 16000);
  const std::string data = test::program("ude2-data") + " render ";
  auto r = test::run_command(data + dir.file("a.bvh") + " --compare " + dir.file("b.bvh") + " --audio " +
                             dir.file("tone.wav") + " --labels GT,sample --size 160x120 --out " + dir.file("cmp.mp4"));
  INFO(r.output);
  REQUIRE(r.status == 0);
  CHECK_THAT(r.output, Contains("H.264 320x120, 2 panel(s), 60 frames, 2.00 s, with AAC audio"));
  const auto p = render::probe_video(dir.file("cmp.mp4"));
  CHECK(p.audio_streams == 1);
  CHECK(std::abs(p.audio_duration - p.video_duration) <= 1.0 / 30);
  r = test::run_command(data + dir.file("a.bvh") + " --out " + dir.file("a.png"));
  CHECK(r.status == 0);
  CHECK(fs::exists(dir.file("a.png")));

  const auto fails = [&](const std::string& args, const std::string& message) {
    const auto f = test::run_command(data + args);
    INFO(f.output);
    CHECK(f.status == 2);
    CHECK_THAT(f.output, Contains(message));
    CHECK_FALSE(fs::exists(dir.file("bad.mp4")));
  };
  fails(dir.file("a.bvh") + " --out " + dir.file("bad.gif"), "expected FILE.mp4 (video) or FILE.png (pose strip)");
  fails(dir.file("a.bvh") + " --compare " + dir.file("b.bvh") + " --out " + dir.file("bad.png"), "only in a video");
  fails(dir.file("a.bvh") + " --labels x,y --out " + dir.file("bad.mp4"), "2 labels for 1 clips");
  fails(dir.file("a.bvh") + " --audio " + dir.file("none.wav") + " --out " + dir.file("bad.mp4"),
        "none.wav: no such file");
  fails(dir.file("a.bvh") + " --size 100x99 --out " + dir.file("bad.mp4"), "expected even sizes");
  fails(dir.file("a.bvh") + " --size big --out " + dir.file("bad.mp4"), "--size big: expected WIDTHxHEIGHT");
  fails(dir.file("none.bvh") + " --out " + dir.file("bad.mp4"), "none.bvh");
}
