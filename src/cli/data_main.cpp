// ude2-data: inspect, convert, render and summarise data; generate the synthetic world.
#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <iterator>
#include <sstream>
#include <map>
#include <thread>
#include <tuple>

#include <ATen/Parallel.h>
#include <torch/torch.h>

#include "cli/common.h"
#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"
#include "io/audio.h"
#include "core/runtime.h"
#include "data/dataset.h"
#include "data/inspect.h"
#include "encoders/clip_bpe.h"
#include "encoders/word_tokenizer.h"
#include "core/progress.h"
#include "io/motion_file.h"
#include "render/video.h"
#include "synth/world.h"

int main(int argc, char** argv) {
  CLI::App app{"ude2-data: inspect, convert and summarise motion, audio and dataset files."};
  app.require_subcommand(1);

  auto* env = app.add_subcommand("env", "print the LibTorch build, BLAS and thread settings this binary runs with");
  int64_t threads = 0;
  env->add_option("--threads", threads, "intra-op threads to set (0: all cores)");

  auto* info = app.add_subcommand("info", "summarise motion (bvh, npz, npy, pkl), audio or TextGrid files");
  std::vector<std::string> info_files;
  info->add_option("files", info_files, "files to describe")->required();

  auto* convert = app.add_subcommand("convert", "convert motion between BVH, ude2's motion npz and SMPL-X npz");
  std::string in, out, skeleton;
  bool joints = false;
  double fps = 0;
  convert->add_option("input", in, "input motion, by content: BVH, ude2's npz, SMPL-X / AMASS npz, AIST++ pickle")
      ->required();
  convert->add_option("output", out, "output motion, by name: F.bvh, F.npz (ude2's motion npz) or F.smplx.npz "
                                     "(SMPL-X in the BEAT2 / AMASS layout, y-up; smplx55 joints only)")
      ->required();
  convert->add_flag("--joints", joints, "F.npz output: also store FK joint positions [T, J, 3] as 'joints'");
  convert->add_option("--skeleton", skeleton, "skeleton preset of an npz input without one (smpl24, smplx55): AMASS-like "
                                              "poses (165 columns default to smplx55) or ude2-generate's old layout");
  convert->add_option("--fps", fps, "resample to this frame rate");

  auto* synth = app.add_subcommand("synth", "generate the synthetic world: paired text, music and speech motion data");
  ude2::synth::SynthOptions so;
  const ude2::synth::SynthOptions defaults;  // --clips scales the other domains as the defaults relate
  std::string domains = "text,music,speech", preview;
  int64_t clips = -1;
  synth->add_option("--out", so.out, "output folder")->required();
  synth->add_option("--domains", domains, "comma-separated: text, music, speech");
  int64_t music_pieces = -1, speech_clips = -1;
  synth->add_option("--clips", clips, fmt::format("text clips (default {}; music pieces and speech clips scale with it, "
                                                  "as {} and {} do with {})", defaults.text_clips,
                                                  defaults.music_pieces, defaults.speech_clips, defaults.text_clips));
  synth->add_option("--music-pieces", music_pieces, "music pieces (overrides the scaling of --clips)")->check(CLI::NonNegativeNumber);
  synth->add_option("--speech-clips", speech_clips, "speech clips (overrides the scaling of --clips)")->check(CLI::NonNegativeNumber);
  synth->add_option("--seed", so.seed, "seed: the same seed gives byte-identical files");
  synth->add_option("--music-seconds", so.music_seconds, "duration of each music piece");
  synth->add_option("--preview", preview, "also draw a few clips per domain as PNG pose strips into this folder");

  auto* stats = app.add_subcommand("stats", "print clip counts, durations and label balance of a config's datasets");
  ude2::cli::ConfigArgs stats_args;
  ude2::cli::add_config_options(*stats, stats_args);

  auto* tokenize = app.add_subcommand("tokenize", "print the token ids of texts, one text per line (CLIP: the 77 ids)");
  std::string tokenizer_kind = "clip", tokenizer_vocab, tokenize_file;
  std::vector<std::string> tokenize_texts;
  tokenize->add_option("--tokenizer", tokenizer_kind, "clip (BPE, 77 ids) or words (a word vocabulary; needs --vocab)")
      ->check(CLI::IsMember({"clip", "words"}));
  tokenize->add_option("--vocab", tokenizer_vocab, "clip: bpe_simple_vocab_16e6.txt.gz (default: found under data/clip or ../shared/data/clip); words: the vocabulary file");
  tokenize->add_option("--file", tokenize_file, "read the texts from this file, one per line ('-': standard input)");
  tokenize->add_option("texts", tokenize_texts, "texts to tokenize");

  auto* pcm = app.add_subcommand("pcm", "decode audio to 16 kHz mono 16-bit PCM (s16le) on stdout: the input of "
                                       "ude2-generate --stream");
  std::string pcm_file;
  bool pcm_realtime = false;
  pcm->add_option("file", pcm_file, "audio file (wav, flac, ogg, mp3)")->required();
  pcm->add_flag("--realtime", pcm_realtime, "write at the pace of the audio (20 ms blocks), as a microphone would");

  auto* render = app.add_subcommand("render", "draw motion as an H.264 video with sound (.mp4) or a pose strip (.png); "
                                             "--compare places several clips side by side");
  std::string render_motion, render_out, render_audio, render_size = "640x480", render_caption, render_skeleton;
  std::vector<std::string> render_compare, render_labels;
  render->add_option("motion", render_motion, "motion file (.bvh, ude2 / AMASS-like .npz, AIST++ .pkl)")->required();
  render->add_option("--compare", render_compare, "more motion files, drawn side by side with the first (mp4 only)");
  render->add_option("--out", render_out, "FILE.mp4 (video) or FILE.png (pose strip)")->required();
  render->add_option("--audio", render_audio, "audio muxed from t = 0 (music or speech; wav, flac, ogg, mp3)");
  render->add_option("--labels", render_labels, "a label per clip drawn in bold (default with --compare: the file "
                                                "names)")->delimiter(',');
  render->add_option("--caption", render_caption, "text on every panel (default without --compare: the file name)");
  render->add_option("--size", render_size, "pixels per panel, WIDTHxHEIGHT (default 640x480)");
  render->add_option("--skeleton", render_skeleton, "skeleton preset of an npz input without one (smpl24, smplx55): "
                                                   "AMASS-like poses or ude2-generate's old layout");

  std::string log_level = "warn";
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error");

  return ude2::cli::run_main(app, argc, argv, [&] {
    ude2::log::init(log_level);
    if (*env) {
      const int n = ude2::runtime::set_threads(threads);
      std::cout << "ude2 " << UDE2_VERSION << "\nintra-op threads: " << n << "\n" << at::get_parallel_info() << "\n"
                << at::show_config() << "\n";
    } else if (*info) {
      ude2::runtime::set_threads(1);
      for (const auto& f : info_files) std::cout << ude2::describe_file(f) << "\n";
    } else if (*convert) {
      ude2::runtime::set_threads(1);
      std::cout << ude2::convert_motion(in, out, joints, skeleton, fps) << "\n";
    } else if (*synth) {
      ude2::runtime::set_threads(1);
      so.domains.clear();
      std::stringstream ss(domains);
      for (std::string d; std::getline(ss, d, ',');) so.domains.push_back(d);
      ude2::synth::set_sizes(so, clips, music_pieces, speech_clips);
      // One bar over every clip: speech is written beside text and music, so per-domain bars would share a line.
      std::map<std::string, int64_t> done_of, total_of;
      auto wanted = [&](const std::string& d) { return std::count(so.domains.begin(), so.domains.end(), d) > 0; };
      if (wanted("text")) total_of["text"] = so.text_clips;
      if (wanted("music")) total_of["music"] = so.music_pieces;
      if (wanted("speech")) total_of["speech"] = so.speech_clips;
      int64_t all = 0;
      for (const auto& [d, n] : total_of) all += n;
      ude2::Progress bar("synth", all, "clip");
      const auto summary = ude2::synth::write_synth_world(so, [&](const std::string& domain, int64_t done, int64_t) {
        done_of[domain] = done;
        int64_t sum = 0;
        std::string note;
        for (const auto& [d, n] : total_of) {
          sum += done_of[d];
          note += (note.empty() ? "" : ", ") + d + " " + std::to_string(done_of[d]) + "/" + std::to_string(n);
        }
        bar.update(sum, note);
      });
      bar.finish();
      std::cout << "synthetic world in " << so.out << ": " << summary.text_clips << " text clips ("
                << fmt::format("{:.1f}", summary.text_seconds / 60) << " min), " << summary.music_pieces
                << " music pieces (" << fmt::format("{:.1f}", summary.music_seconds / 60) << " min), "
                << summary.speech_clips << " speech clips (" << fmt::format("{:.1f}", summary.speech_seconds / 60)
                << " min), " << summary.files << " files\n";
      if (!preview.empty()) {
        for (const auto& png : ude2::synth::write_previews(so.out, preview, 3)) std::cout << "preview " << png << "\n";
      }
    } else if (*tokenize) {
      std::vector<std::string> texts = tokenize_texts;
      if (!tokenize_file.empty()) {
        std::stringstream lines(tokenize_file == "-" ? std::string(std::istreambuf_iterator<char>(std::cin), {})
                                                     : ude2::fs::read_file(tokenize_file));
        for (std::string line; std::getline(lines, line);) {
          if (!line.empty() && line.back() == '\r') line.pop_back();
          texts.push_back(line);
        }
      }
      if (texts.empty()) throw ude2::UserError("tokenize: give texts on the command line or --file FILE");
      auto print = [](const std::vector<int64_t>& ids) {
        for (size_t i = 0; i < ids.size(); ++i) std::cout << (i ? " " : "") << ids[i];
        std::cout << "\n";
      };
      if (tokenizer_kind == "clip") {
        const ude2::encoders::ClipTokenizer clip(tokenizer_vocab.empty() ? ude2::encoders::default_clip_vocab()
                                                                         : tokenizer_vocab);
        for (const auto& t : texts) print(clip.tokenize(t));
      } else {
        if (tokenizer_vocab.empty()) throw ude2::UserError("tokenize --tokenizer words: --vocab FILE is required");
        const auto words = ude2::encoders::WordTokenizer::load(tokenizer_vocab);
        for (const auto& t : texts) print(words.encode(t));
      }
    } else if (*pcm) {
      const auto audio = ude2::io::decode_audio(pcm_file, ude2::io::kAudioRate).samples.contiguous();
      const float* x = audio.data_ptr<float>();
      const int64_t n = audio.numel(), block = ude2::io::kAudioRate / 50;
      const auto start = std::chrono::steady_clock::now();
      std::vector<int16_t> out;
      for (int64_t at = 0; at < n; at += block) {
        const int64_t m = std::min(block, n - at);
        out.resize(static_cast<size_t>(m));
        for (int64_t i = 0; i < m; ++i)
          out[i] = static_cast<int16_t>(std::lround(std::clamp(x[at + i], -1.0f, 32767.0f / 32768.0f) * 32768.0f));
        if (pcm_realtime)  // block k leaves once its last sample would have been recorded
          std::this_thread::sleep_until(start + std::chrono::microseconds((at + m) * 1000000 / ude2::io::kAudioRate));
        if (std::fwrite(out.data(), sizeof(int16_t), out.size(), stdout) != out.size())
          throw ude2::UserError("stdout: " + ude2::fs::errno_message(errno));
        std::fflush(stdout);
      }
    } else if (*render) {
      ude2::runtime::set_threads(1);
      std::vector<std::string> files{render_motion};
      files.insert(files.end(), render_compare.begin(), render_compare.end());
      std::string ext = render_out.size() >= 4 ? render_out.substr(render_out.size() - 4) : "";
      for (auto& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
      if (ext != ".mp4" && ext != ".png")
        throw ude2::UserError("--out " + render_out + ": expected FILE.mp4 (video) or FILE.png (pose strip)");
      if (ext == ".png" && files.size() > 1) throw ude2::UserError("--compare: side by side only in a video (.mp4)");
      if (ext == ".png" && !render_audio.empty()) throw ude2::UserError("--audio: only for a video (.mp4)");
      if (!render_labels.empty() && render_labels.size() != files.size())
        throw ude2::UserError("--labels: " + std::to_string(render_labels.size()) + " labels for " +
                              std::to_string(files.size()) + " clips");
      if (!render_audio.empty() && !ude2::fs::exists(render_audio))
        throw ude2::UserError("--audio " + render_audio + ": no such file");
      ude2::render::VideoOptions vo;
      std::tie(vo.width, vo.height) = ude2::cli::parse_size(render_size, "--size");
      ude2::render::validate(vo);
      std::vector<ude2::render::VideoPanel> panels;
      for (size_t i = 0; i < files.size(); ++i) {
        const std::string name = std::filesystem::path(files[i]).filename().string();
        ude2::render::VideoPanel p;
        p.clip = ude2::io::read_motion(files[i], render_skeleton);
        p.label = !render_labels.empty() ? render_labels[i] : files.size() > 1 ? name : "";
        p.caption = !render_caption.empty() ? render_caption : files.size() > 1 ? "" : name;
        panels.push_back(std::move(p));
      }
      if (ext == ".png") {
        ude2::render::write_strip(panels[0].clip, render_out, 8, panels[0].caption);
        std::cout << "wrote " << render_out << " (pose strip of " << panels[0].clip.num_frames() << " frames)\n";
      } else {
        const auto st = ude2::render::write_video(panels, render_out, render_audio, vo);
        std::cout << fmt::format("wrote {} (H.264 {}x{}, {} panel(s), {} frames, {:.2f} s{}; drawn at {:.0f} frames/s, "
                                 "encoded at {:.0f} frames/s)\n",
                                 render_out, vo.width * static_cast<int>(panels.size()), vo.height, panels.size(),
                                 st.frames, st.duration, st.audio ? ", with AAC audio" : "",
                                 st.frames / std::max(1e-9, st.render_seconds),
                                 st.frames / std::max(1e-9, st.encode_seconds));
      }
    } else if (*stats) {
      auto doc = ude2::config::load(stats_args.config);
      for (const auto& s : stats_args.sets) ude2::config::apply_override(doc, s);
      ude2::runtime::set_threads(0);
      std::cout << ude2::dataset_stats(doc);
    }
    return 0;
  });
}
