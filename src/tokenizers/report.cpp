#include "tokenizers/report.h"

#include <algorithm>
#include <chrono>

#include <torch/torch.h>

#include "core/checkpoint.h"
#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"
#include "render/figures.h"
#include "tokenizers/evaluate.h"
#include "tokenizers/train_task.h"

namespace ude2::tokenizers {

TokenizerEvalResult evaluate_checkpoint(const std::string& checkpoint, const config::Document& doc,
                                        const TokenizerEvalRequest& request) {
  if (request.split != "train" && request.split != "val" && request.split != "test")
    throw UserError("--split = " + quote(request.split) + ": expected train, val or test");
  config::Reader root(&doc.json, "", &doc.sources);
  TokenizerDataOptions data;
  root.section("data", data);
  auto tokenizer = Tokenizer::load(checkpoint);
  const auto state = read_checkpoint_state(checkpoint);
  const auto clips = load_split_clips(data, request.split, request.max_clips);
  if (clips.empty())
    throw UserError("split " + quote(request.split) + " of data.datasets has no clips of domain " + quote(data.domain));
  const int64_t window = request.window > 0 ? request.window : data.window.length;
  const auto t0 = std::chrono::steady_clock::now();
  const auto r =
      evaluate_tokenizer(*tokenizer, clips, window, data.window.batch_size, static_cast<bool>(request.embed));
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  // FID of the whole-clip reconstructions against the ground truth in the motion AE's space (needs 2+ clips).
  double fid = -1;
  if (request.embed) {
    if (clips.size() < 2)
      throw UserError("--motion-ae: reconstruction FID needs at least 2 clips, the split has " +
                      std::to_string(clips.size()));
    fid = metrics::fid(request.embed(clips).to(torch::kDouble), request.embed(r.reconstructions).to(torch::kDouble));
  }

  TokenizerEvalResult out;
  Json& j = out.report;
  j["checkpoint"] = checkpoint;
  j["step"] = state.step;
  j["part"] = tokenizer->part().name;
  j["domain"] = tokenizer->domain();
  j["two_stage"] = tokenizer->options().two_stage;
  j["reinit"] = tokenizer->options().quantizer.reinit.enabled;
  j["split"] = request.split;
  j["clips"] = r.clips;
  j["frames"] = r.frames;
  j["window"] = window;
  j["mpjpe"] = r.errors.mpjpe;
  j["mpjve"] = r.errors.mpjve;
  j["mpjae"] = r.errors.mpjae;
  j["mpjpe_l1"] = r.errors.mpjpe_l1;  // the official code's F.l1_loss figures (the paper's Table 4 scale)
  j["mpjve_l1"] = r.errors.mpjve_l1;
  j["mpjae_l1"] = r.errors.mpjae_l1;
  j["whole_clip_mpjpe"] = r.whole.mpjpe;
  j["whole_clip_mpjve"] = r.whole.mpjve;
  j["whole_clip_mpjae"] = r.whole.mpjae;
  j["root_error"] = r.split.root;
  j["pose_error"] = r.split.pose;
  j["whole_clip_root_error"] = r.whole_split.root;
  j["whole_clip_pose_error"] = r.whole_split.pose;
  for (size_t k = 0; k < r.joint_names.size(); ++k) j["joint_mpjpe"][r.joint_names[k]] = r.joint_mpjpe[k];
  if (fid >= 0) {
    j["fid"] = fid;
    j["fid_motion_ae"] = request.embedder;
  }
  j["reconstruction_l1"] = r.reconstruction;
  j["activation_rate"] = r.usage.activation_rate;
  j["active_codes"] = r.usage.active;
  j["codebook_size"] = tokenizer->codebook_size();
  j["perplexity"] = r.usage.perplexity;
  j["frames_per_second"] = secs > 0 ? static_cast<double>(r.frames) / secs : 0.0;
  std::vector<double> counts(r.counts.data_ptr<double>(), r.counts.data_ptr<double>() + r.counts.numel());
  j["code_counts"] = counts;

  out.markdown = "| tokenizer | step | split | clips | frames | MPJPE (m) | pose (m) | root (m) | MPJVE (m/frame) | "
                 "MPJAE (m/frame^2) | MPJPE / MPJVE / MPJAE L1 (official) | whole-clip MPJPE (m) | whole pose (m) | "
                 "whole root (m) | FID | rec L1 | activation | perplexity |\n"
                 "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";
  out.markdown +=
      fmt::format("| {}/{} ({}{}) | {} | {} | {} | {} | {:.4f} | {:.4f} | {:.4f} | {:.5f} | {:.5f} | "
                  "{:.4f} / {:.5f} / {:.5f} | {:.4f} | {:.4f} | {:.4f} | {} | {:.4f} | {:.1f}% ({}/{}) | "
                  "{:.1f} |\n",
                  tokenizer->part().name, tokenizer->domain(),
                  tokenizer->options().two_stage ? "two-stage" : "single-stage",
                  tokenizer->options().quantizer.reinit.enabled ? ", re-init" : "", state.step, request.split, r.clips,
                  r.frames, r.errors.mpjpe, r.split.pose, r.split.root, r.errors.mpjve, r.errors.mpjae,
                  r.errors.mpjpe_l1, r.errors.mpjve_l1, r.errors.mpjae_l1, r.whole.mpjpe, r.whole_split.pose,
                  r.whole_split.root, fid >= 0 ? fmt::format("{:.4f}", fid) : std::string("-"), r.reconstruction,
                  100.0 * r.usage.activation_rate, r.usage.active, tokenizer->codebook_size(), r.usage.perplexity);
  // The five joints with the largest tiled MPJPE: where a tokenizer loses most.
  std::vector<size_t> order(r.joint_names.size());
  for (size_t k = 0; k < order.size(); ++k) order[k] = k;
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return r.joint_mpjpe[a] > r.joint_mpjpe[b]; });
  if (!order.empty()) {
    out.markdown += "\nlargest joint errors (tiled MPJPE, m):";
    for (size_t k = 0; k < std::min<size_t>(5, order.size()); ++k)
      out.markdown += fmt::format(" {} {:.4f}{}", r.joint_names[order[k]], r.joint_mpjpe[order[k]],
                                  k + 1 < std::min<size_t>(5, order.size()) ? "," : "");
    out.markdown += "\n";
  }
  if (!request.out_dir.empty()) {
    fs::make_directories(request.out_dir);
    const std::string png = fs::join(request.out_dir, "activation.png");
    render::write_activation_histogram(
        counts, png,
        fmt::format("{}/{} code activation on {} ({})", tokenizer->part().name, tokenizer->domain(), request.split,
                    tokenizer->options().quantizer.reinit.enabled ? "re-init" : "no re-init"));
    j["activation_png"] = png;
    fs::write_file_atomic(fs::join(request.out_dir, "tokenizer_eval.json"), j.dump(2) + "\n");
    log::info("eval", "wrote {} and {}", fs::join(request.out_dir, "tokenizer_eval.json"), png);
  }
  return out;
}

}  // namespace ude2::tokenizers
