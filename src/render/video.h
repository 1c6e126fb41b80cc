// Motion to video: panels of shaded figures side by side, encoded as H.264 in an mp4 with the condition's
// audio as AAC, through FFmpeg's libraries (libavformat, libavcodec, libswscale); and the PNG pose strip drawn the
// same way.
#pragma once

#include <string>
#include <vector>

#include <torch/types.h>

#include "motion/clip.h"
#include "render/scene.h"

namespace ude2::render {

struct VideoOptions {
  int width = 640;                  // pixels per panel (even)
  int height = 480;                 // pixels (even)
  int crf = 20;                     // x264 constant rate factor: lower is better and larger (0-51)
  std::string preset = "veryfast";  // x264 speed preset (ultrafast ... veryslow)
  double fps = 0;                   // video frame rate; 0: the first panel's clip rate
  CameraOptions camera;             // per panel; each camera follows its own root
};

struct VideoPanel {
  MotionClip clip;
  std::string label;    // drawn in bold at the top: "GT", a model's name; may be empty
  std::string caption;  // the text condition or the file name; may be empty
};

struct VideoStats {
  int64_t frames = 0;         // video frames written
  double duration = 0;        // seconds of video
  double render_seconds = 0;  // drawing the panels
  double encode_seconds = 0;  // colour conversion, encoding, muxing
  bool audio = false;         // an audio stream was written
};

// UserError unless the options can be encoded (even sizes of at least 16, crf in 0-51, fps >= 0).
void validate(const VideoOptions& options);

// Panels side by side (width * panels x height) for the longest clip's duration, shorter clips holding their
// last frame. `audio` [N] mono float at `audio_rate` (undefined: no audio stream) is muxed from t = 0, cut or
// padded with silence to the video's duration. Written to "<path>.tmp-<pid>" and renamed: a failure leaves no
// file. UserError naming the path for no panels, an encoder FFmpeg lacks, a write error.
VideoStats write_video(const std::vector<VideoPanel>& panels, const std::string& mp4_path, const torch::Tensor& audio,
                       int audio_rate, const VideoOptions& options = {});

// The same with the audio decoded from `audio_path` (any file io::decode_audio reads; empty: none) at 44.1 kHz.
VideoStats write_video(const std::vector<VideoPanel>& panels, const std::string& mp4_path,
                       const std::string& audio_path, const VideoOptions& options = {});

// `frames` evenly spaced frames of the whole clip (the first and the last included), shaded as in the video, in
// a row of 200 x 300 panels, each with its time; `caption` on the first panel; seen by `camera` (strip_camera():
// the video's camera, closer). UserError: frames < 1, an empty clip, an unwritable path.
CameraOptions strip_camera(double azimuth_deg = 30.0);
void write_strip(const MotionClip& clip, const std::string& png_path, int frames = 8, const std::string& caption = "",
                 const CameraOptions& camera = strip_camera());

// A video's streams as FFmpeg reads them back: what `ffprobe` shows, for tests and `ude2-data inspect`.
struct VideoProbe {
  int video_streams = 0, audio_streams = 0;
  std::string video_codec, audio_codec;  // e.g. "h264", "aac"
  int width = 0, height = 0;
  double fps = 0;
  int64_t video_frames = 0;                       // packets counted in the file
  double video_duration = 0, audio_duration = 0;  // seconds, from the streams' packets
  int audio_rate = 0;
};
VideoProbe probe_video(const std::string& path);

}  // namespace ude2::render
