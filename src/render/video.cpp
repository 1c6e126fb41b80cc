#include "render/video.h"

#include <cairo.h>
#include <unistd.h>

extern "C" {
#include <libavcodec/avcodec.h>
#include <libavformat/avformat.h>
#include <libavutil/channel_layout.h>
#include <libavutil/imgutils.h>
#include <libavutil/opt.h>
#include <libswscale/swscale.h>
}

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <memory>

#include "core/error.h"
#include "core/fs.h"
#include "io/audio.h"

namespace ude2::render {

namespace {

std::string av_error(int code) {
  char buf[AV_ERROR_MAX_STRING_SIZE] = {0};
  av_strerror(code, buf, sizeof buf);
  return buf;
}

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

// One output stream: its encoder and the stream it feeds.
struct Stream {
  AVCodecContext* codec = nullptr;
  AVStream* stream = nullptr;
  AVFrame* frame = nullptr;
  ~Stream() {
    av_frame_free(&frame);
    avcodec_free_context(&codec);
  }
};

// An mp4 being written: H.264 video from BGRx frames, optional mono AAC audio; the file is a temporary until
// finish() renames it.
class Mp4Writer {
 public:
  Mp4Writer(const std::string& path, int width, int height, double fps, int audio_rate, const VideoOptions& o)
      : path_(path), tmp_(path + ".tmp-" + std::to_string(::getpid())), width_(width), height_(height) {
    av_log_set_level(AV_LOG_ERROR);  // x264's statistics and the muxer's notes are not the user's business
    int rc = avformat_alloc_output_context2(&format_, nullptr, "mp4", tmp_.c_str());
    if (rc < 0 || !format_) fail("cannot set up the mp4 muxer", rc);
    open_video(fps, o);
    if (audio_rate > 0) open_audio(audio_rate);
    rc = avio_open(&format_->pb, tmp_.c_str(), AVIO_FLAG_WRITE);
    if (rc < 0) fail("cannot open for writing", rc);
    AVDictionary* opts = nullptr;
    av_dict_set(&opts, "movflags", "+faststart", 0);  // the index first: players start before the end arrives
    rc = avformat_write_header(format_, &opts);
    av_dict_free(&opts);
    if (rc < 0) fail("cannot write the mp4 header", rc);
    scaler_ = sws_getContext(width, height, AV_PIX_FMT_BGR0, width, height, AV_PIX_FMT_YUV420P, SWS_BILINEAR, nullptr,
                             nullptr, nullptr);
    if (!scaler_) fail("cannot set up the colour conversion", 0);
  }

  ~Mp4Writer() {
    sws_freeContext(scaler_);
    if (format_) {
      if (format_->pb) avio_closep(&format_->pb);
      avformat_free_context(format_);
    }
    if (!finished_) std::remove(tmp_.c_str());
  }

  bool has_audio() const { return audio_.codec != nullptr; }

  // One video frame from a BGRx image (cairo's RGB24) with `stride` bytes per row.
  void add_video(const unsigned char* bgrx, int stride) {
    int rc = av_frame_make_writable(video_.frame);
    if (rc < 0) fail("cannot get a frame buffer", rc);
    const uint8_t* src[1] = {bgrx};
    const int src_stride[1] = {stride};
    sws_scale(scaler_, src, src_stride, 0, height_, video_.frame->data, video_.frame->linesize);
    video_.frame->pts = video_frames_++;
    send(video_, video_.frame);
  }

  // Audio samples (mono float) appended to the stream; whole encoder frames are sent as they fill.
  void add_audio(const float* samples, int64_t n) {
    pending_.insert(pending_.end(), samples, samples + n);
    const int size = audio_.codec->frame_size;
    size_t at = 0;
    while (pending_.size() - at >= static_cast<size_t>(size)) {
      send_audio(pending_.data() + at, size);
      at += static_cast<size_t>(size);
    }
    pending_.erase(pending_.begin(), pending_.begin() + static_cast<std::ptrdiff_t>(at));
  }

  void finish() {
    if (has_audio()) {
      if (!pending_.empty()) send_audio(pending_.data(), static_cast<int>(pending_.size()));  // a short last frame
      pending_.clear();
      send(audio_, nullptr);
    }
    send(video_, nullptr);
    int rc = av_write_trailer(format_);
    if (rc < 0) fail("cannot finish the mp4", rc);
    rc = avio_closep(&format_->pb);
    if (rc < 0) fail("cannot close", rc);
    if (std::rename(tmp_.c_str(), path_.c_str()) != 0)
      throw UserError(path_ + ": cannot rename the finished video into place (" + fs::errno_message(errno) + ")");
    finished_ = true;
  }

 private:
  [[noreturn]] void fail(const std::string& what, int rc) const {
    throw UserError(path_ + ": " + what + (rc < 0 ? " (" + av_error(rc) + ")" : std::string()));
  }

  void open_video(double fps, const VideoOptions& o) {
    const AVCodec* codec = avcodec_find_encoder_by_name("libx264");
    if (!codec) codec = avcodec_find_encoder(AV_CODEC_ID_H264);
    if (!codec) fail("this FFmpeg has no H.264 encoder (Debian's libavcodec59 links libx264)", 0);
    video_.stream = avformat_new_stream(format_, nullptr);
    video_.codec = avcodec_alloc_context3(codec);
    if (!video_.stream || !video_.codec) fail("out of memory setting up the video stream", 0);
    AVCodecContext* c = video_.codec;
    c->width = width_;
    c->height = height_;
    c->framerate = av_d2q(fps, 100000);
    c->time_base = av_inv_q(c->framerate);
    c->pix_fmt = AV_PIX_FMT_YUV420P;
    c->gop_size = std::max(1, static_cast<int>(std::lround(2 * fps)));  // a key frame every 2 s: seekable
    c->thread_count = 0;                                                // x264 picks its threads
    if (format_->oformat->flags & AVFMT_GLOBALHEADER) c->flags |= AV_CODEC_FLAG_GLOBAL_HEADER;
    if (std::string(codec->name) == "libx264") {
      av_opt_set(c->priv_data, "preset", o.preset.c_str(), 0);
      av_opt_set(c->priv_data, "crf", std::to_string(o.crf).c_str(), 0);
    }
    int rc = avcodec_open2(c, codec, nullptr);
    if (rc < 0) fail("cannot open the H.264 encoder", rc);
    rc = avcodec_parameters_from_context(video_.stream->codecpar, c);
    if (rc < 0) fail("cannot describe the video stream", rc);
    video_.stream->time_base = c->time_base;
    video_.stream->avg_frame_rate = c->framerate;
    video_.frame = av_frame_alloc();
    if (!video_.frame) fail("out of memory allocating a frame", 0);
    video_.frame->format = c->pix_fmt;
    video_.frame->width = width_;
    video_.frame->height = height_;
    rc = av_frame_get_buffer(video_.frame, 0);
    if (rc < 0) fail("cannot allocate a video frame", rc);
  }

  void open_audio(int rate) {
    const AVCodec* codec = avcodec_find_encoder(AV_CODEC_ID_AAC);
    if (!codec) fail("this FFmpeg has no AAC encoder", 0);
    audio_.stream = avformat_new_stream(format_, nullptr);
    audio_.codec = avcodec_alloc_context3(codec);
    if (!audio_.stream || !audio_.codec) fail("out of memory setting up the audio stream", 0);
    AVCodecContext* c = audio_.codec;
    c->sample_fmt = AV_SAMPLE_FMT_FLTP;  // mono: planar and interleaved float are the same bytes
    c->sample_rate = rate;
    av_channel_layout_default(&c->ch_layout, 1);
    c->bit_rate = 128000;
    c->time_base = AVRational{1, rate};
    if (format_->oformat->flags & AVFMT_GLOBALHEADER) c->flags |= AV_CODEC_FLAG_GLOBAL_HEADER;
    int rc = avcodec_open2(c, codec, nullptr);
    if (rc < 0) fail("cannot open the AAC encoder", rc);
    rc = avcodec_parameters_from_context(audio_.stream->codecpar, c);
    if (rc < 0) fail("cannot describe the audio stream", rc);
    audio_.stream->time_base = c->time_base;
    audio_.frame = av_frame_alloc();
    if (!audio_.frame) fail("out of memory allocating a frame", 0);
    audio_.frame->format = c->sample_fmt;
    audio_.frame->sample_rate = rate;
    audio_.frame->nb_samples = c->frame_size;
    rc = av_channel_layout_copy(&audio_.frame->ch_layout, &c->ch_layout);
    if (rc < 0) fail("cannot set the audio layout", rc);
    rc = av_frame_get_buffer(audio_.frame, 0);
    if (rc < 0) fail("cannot allocate an audio frame", rc);
  }

  void send_audio(const float* samples, int n) {
    int rc = av_frame_make_writable(audio_.frame);
    if (rc < 0) fail("cannot get an audio buffer", rc);
    audio_.frame->nb_samples = n;
    std::copy(samples, samples + n, reinterpret_cast<float*>(audio_.frame->data[0]));
    audio_.frame->pts = audio_samples_;
    audio_samples_ += n;
    send(audio_, audio_.frame);
  }

  // Send a frame (nullptr: flush) and write every packet the encoder has ready.
  void send(Stream& s, AVFrame* frame) {
    int rc = avcodec_send_frame(s.codec, frame);
    if (rc < 0) fail("cannot encode", rc);
    AVPacket* packet = av_packet_alloc();
    if (!packet) fail("out of memory allocating a packet", 0);
    for (;;) {
      rc = avcodec_receive_packet(s.codec, packet);
      if (rc == AVERROR(EAGAIN) || rc == AVERROR_EOF) break;
      if (rc < 0) {
        av_packet_free(&packet);
        fail("cannot encode", rc);
      }
      av_packet_rescale_ts(packet, s.codec->time_base, s.stream->time_base);
      packet->stream_index = s.stream->index;
      rc = av_interleaved_write_frame(format_, packet);
      if (rc < 0) {
        av_packet_free(&packet);
        fail("cannot write", rc);
      }
    }
    av_packet_free(&packet);
  }

  std::string path_, tmp_;
  int width_, height_;
  AVFormatContext* format_ = nullptr;
  SwsContext* scaler_ = nullptr;
  Stream video_, audio_;
  std::vector<float> pending_;
  int64_t video_frames_ = 0, audio_samples_ = 0;
  bool finished_ = false;
};

// A cairo RGB24 image surface and its context.
struct Surface {
  Surface(int w, int h) : surface(cairo_image_surface_create(CAIRO_FORMAT_RGB24, w, h)), cr(cairo_create(surface)) {}
  ~Surface() {
    cairo_destroy(cr);
    cairo_surface_destroy(surface);
  }
  Surface(const Surface&) = delete;
  Surface& operator=(const Surface&) = delete;
  cairo_surface_t* surface;
  cairo_t* cr;
};

}  // namespace

void validate(const VideoOptions& o) {
  if (o.width < 16 || o.width % 2 || o.height < 16 || o.height % 2)
    throw UserError("video size " + std::to_string(o.width) + "x" + std::to_string(o.height) +
                    ": expected even sizes of at least 16 (H.264 4:2:0)");
  if (o.crf < 0 || o.crf > 51) throw UserError("video crf " + std::to_string(o.crf) + ": expected 0-51");
  if (!(o.fps >= 0) || o.fps > 240)
    throw UserError("video fps " + std::to_string(o.fps) + ": expected 0 (the clip's) to 240");
  static const char* presets[] = {"ultrafast", "superfast", "veryfast", "faster",  "fast",
                                  "medium",    "slow",      "slower",   "veryslow"};
  if (std::none_of(std::begin(presets), std::end(presets), [&](const char* p) { return o.preset == p; }))
    throw UserError("video preset " + quote(o.preset) +
                    ": expected one of ultrafast, superfast, veryfast, faster, "
                    "fast, medium, slow, slower, veryslow");
}

VideoStats write_video(const std::vector<VideoPanel>& panels, const std::string& mp4_path, const torch::Tensor& audio,
                       int audio_rate, const VideoOptions& options) {
  validate(options);
  if (panels.empty()) throw UserError(mp4_path + ": a video needs at least one clip");
  if (audio.defined() && (audio.dim() != 1 || audio_rate <= 0))
    throw UserError(mp4_path + ": audio must be [N] mono samples at a rate > 0");
  std::vector<Actor> figures;
  double duration = 0;
  for (const auto& p : panels) {
    figures.emplace_back(p.clip, options.camera);
    duration = std::max(duration, figures.back().num_frames() / figures.back().fps());
  }
  const double fps = options.fps > 0 ? options.fps : figures[0].fps();
  const int64_t frames = std::max<int64_t>(1, std::llround(duration * fps));
  const int pw = options.width, ph = options.height, width = pw * static_cast<int>(panels.size());

  std::vector<float> wave;
  if (audio.defined()) {
    const auto a = audio.to(torch::kFloat32).contiguous();
    const int64_t want = std::llround(static_cast<double>(frames) / fps * audio_rate);
    wave.assign(static_cast<size_t>(want), 0.0f);  // cut or padded with silence to the video's duration
    std::copy(a.data_ptr<float>(), a.data_ptr<float>() + std::min<int64_t>(want, a.numel()), wave.begin());
  }

  if (!fs::parent_dir(mp4_path).empty()) fs::make_directories(fs::parent_dir(mp4_path));
  Mp4Writer writer(mp4_path, width, ph, fps, audio.defined() ? audio_rate : 0, options);
  Surface surface(width, ph);
  VideoStats stats;
  size_t audio_at = 0;
  for (int64_t k = 0; k < frames; ++k) {
    const auto t0 = std::chrono::steady_clock::now();
    const double seconds = k / fps;
    for (size_t i = 0; i < figures.size(); ++i) {
      const auto& f = figures[i];
      const int64_t t = std::min<int64_t>(f.num_frames() - 1, std::llround(seconds * f.fps()));
      f.draw(surface.cr, t, static_cast<double>(i) * pw, 0, pw, ph);
      draw_overlay(surface.cr, static_cast<double>(i) * pw, 0, pw, ph, panels[i].label, panels[i].caption, seconds,
                   duration);
      if (i > 0) {  // a thin divider between panels
        cairo_set_source_rgb(surface.cr, 0.3, 0.3, 0.32);
        cairo_rectangle(surface.cr, static_cast<double>(i) * pw - 1, 0, 2, ph);
        cairo_fill(surface.cr);
      }
    }
    cairo_surface_flush(surface.surface);
    const auto t1 = std::chrono::steady_clock::now();
    stats.render_seconds += std::chrono::duration<double>(t1 - t0).count();
    writer.add_video(cairo_image_surface_get_data(surface.surface), cairo_image_surface_get_stride(surface.surface));
    if (writer.has_audio()) {  // the audio up to the end of this frame, so the muxer interleaves them
      const size_t until = std::min(wave.size(), static_cast<size_t>(std::llround((k + 1) / fps * audio_rate)));
      if (until > audio_at) writer.add_audio(wave.data() + audio_at, static_cast<int64_t>(until - audio_at));
      audio_at = std::max(audio_at, until);
    }
    stats.encode_seconds += seconds_since(t1);
  }
  const auto t2 = std::chrono::steady_clock::now();
  if (writer.has_audio() && audio_at < wave.size())
    writer.add_audio(wave.data() + audio_at, static_cast<int64_t>(wave.size() - audio_at));
  writer.finish();
  stats.encode_seconds += seconds_since(t2);
  stats.frames = frames;
  stats.duration = frames / fps;
  stats.audio = audio.defined();
  return stats;
}

VideoStats write_video(const std::vector<VideoPanel>& panels, const std::string& mp4_path,
                       const std::string& audio_path, const VideoOptions& options) {
  if (audio_path.empty()) return write_video(panels, mp4_path, torch::Tensor(), 0, options);
  constexpr int kVideoAudioRate = 44100;
  const auto audio = io::decode_audio(audio_path, kVideoAudioRate);
  return write_video(panels, mp4_path, audio.samples, audio.rate, options);
}

CameraOptions strip_camera(double azimuth_deg) {
  CameraOptions camera;
  camera.azimuth_deg = azimuth_deg;
  camera.distance = 3.6;
  return camera;
}

void write_strip(const MotionClip& clip, const std::string& png_path, int frames, const std::string& caption,
                 const CameraOptions& camera) {
  if (frames < 1) throw UserError(png_path + ": pose strip of frames = " + std::to_string(frames) + ", expected >= 1");
  if (clip.num_frames() == 0) throw UserError(png_path + ": cannot preview an empty clip");
  const Actor figure(clip, camera);
  const int pw = 200, ph = 300;
  Surface surface(pw * frames, ph);
  const int64_t last = figure.num_frames() - 1;
  for (int i = 0; i < frames; ++i) {
    const int64_t t = frames == 1 ? 0 : last * i / (frames - 1);
    figure.draw(surface.cr, t, i * pw, 0, pw, ph);
    draw_overlay(surface.cr, i * pw, 0, pw, ph, "", i == 0 ? caption : "", t / figure.fps(),
                 figure.num_frames() / figure.fps());
    cairo_set_source_rgb(surface.cr, 0.3, 0.3, 0.32);
    cairo_rectangle(surface.cr, i * pw, 0, 1, ph);
    cairo_fill(surface.cr);
  }
  cairo_surface_flush(surface.surface);
  std::string bytes;
  auto append = [](void* closure, const unsigned char* data, unsigned int length) -> cairo_status_t {
    static_cast<std::string*>(closure)->append(reinterpret_cast<const char*>(data), length);
    return CAIRO_STATUS_SUCCESS;
  };
  const cairo_status_t status = cairo_surface_write_to_png_stream(surface.surface, append, &bytes);
  if (status != CAIRO_STATUS_SUCCESS)
    throw UserError(png_path + ": cannot encode PNG (" + cairo_status_to_string(status) + ")");
  if (!fs::parent_dir(png_path).empty()) fs::make_directories(fs::parent_dir(png_path));
  fs::write_file_atomic(png_path, bytes);
}

VideoProbe probe_video(const std::string& path) {
  AVFormatContext* format = nullptr;
  int rc = avformat_open_input(&format, path.c_str(), nullptr, nullptr);
  if (rc < 0) throw UserError(path + ": not a readable video (" + av_error(rc) + ")");
  std::unique_ptr<AVFormatContext*, void (*)(AVFormatContext**)> guard(&format, avformat_close_input);
  rc = avformat_find_stream_info(format, nullptr);
  if (rc < 0) throw UserError(path + ": cannot read the streams (" + av_error(rc) + ")");
  VideoProbe p;
  std::vector<int64_t> end(format->nb_streams, 0), start(format->nb_streams, INT64_MAX);
  for (unsigned i = 0; i < format->nb_streams; ++i) {
    const AVCodecParameters* c = format->streams[i]->codecpar;
    if (c->codec_type == AVMEDIA_TYPE_VIDEO) {
      ++p.video_streams;
      p.video_codec = avcodec_get_name(c->codec_id);
      p.width = c->width;
      p.height = c->height;
      p.fps = av_q2d(format->streams[i]->avg_frame_rate);
    } else if (c->codec_type == AVMEDIA_TYPE_AUDIO) {
      ++p.audio_streams;
      p.audio_codec = avcodec_get_name(c->codec_id);
      p.audio_rate = c->sample_rate;
    }
  }
  // Durations from the packets: each stream's last presentation end, from t = 0 (the AAC encoder's priming
  // packet starts before 0 and is cut by the file's edit list, as players and ffprobe do).
  AVPacket* packet = av_packet_alloc();
  while (av_read_frame(format, packet) >= 0) {
    const int s = packet->stream_index;
    if (packet->pts != AV_NOPTS_VALUE) {
      start[s] = std::min(start[s], packet->pts);
      end[s] = std::max(end[s], packet->pts + packet->duration);
    }
    if (format->streams[s]->codecpar->codec_type == AVMEDIA_TYPE_VIDEO) ++p.video_frames;
    av_packet_unref(packet);
  }
  av_packet_free(&packet);
  for (unsigned i = 0; i < format->nb_streams; ++i) {
    if (start[i] == INT64_MAX) continue;
    const double secs = static_cast<double>(end[i] - std::max<int64_t>(0, start[i])) *
                        av_q2d(format->streams[i]->time_base);
    if (format->streams[i]->codecpar->codec_type == AVMEDIA_TYPE_VIDEO) p.video_duration = secs;
    else if (format->streams[i]->codecpar->codec_type == AVMEDIA_TYPE_AUDIO) p.audio_duration = secs;
  }
  return p;
}

}  // namespace ude2::render
