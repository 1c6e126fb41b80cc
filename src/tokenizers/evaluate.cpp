#include "tokenizers/evaluate.h"

#include <torch/torch.h>

#include "core/error.h"
#include "data/windows.h"

namespace ude2::tokenizers {

namespace {

// Root and root-relative errors, and per-joint MPJPE, over valid frames.
class SplitAccumulator {
 public:
  explicit SplitAccumulator(size_t joints) : joint_sum_(joints, 0.0) {}
  // full_pred / full_gt [B, T, J_all, 3] (metres; joint 0 the root), part [k] the part's joints, mask [B, T].
  void add(const torch::Tensor& full_pred, const torch::Tensor& full_gt, const torch::Tensor& part,
           const torch::Tensor& mask) {
    const auto m = mask.to(torch::kDouble);
    const auto root_p = full_pred.select(2, 0), root_g = full_gt.select(2, 0);  // [B, T, 3]
    root_ += ((root_p - root_g).to(torch::kDouble).norm(2, -1) * m).sum().item<double>();
    const auto rel_p = full_pred.index_select(2, part) - root_p.unsqueeze(2);
    const auto rel_g = full_gt.index_select(2, part) - root_g.unsqueeze(2);
    pose_ += ((rel_p - rel_g).to(torch::kDouble).norm(2, -1) * m.unsqueeze(-1)).sum().item<double>();
    const auto per_joint =
        ((full_pred.index_select(2, part) - full_gt.index_select(2, part)).to(torch::kDouble).norm(2, -1) *
         m.unsqueeze(-1))
            .sum(torch::IntArrayRef{0, 1})
            .contiguous();
    for (size_t j = 0; j < joint_sum_.size(); ++j) joint_sum_[j] += per_joint[static_cast<int64_t>(j)].item<double>();
    frames_ += m.sum().item<double>();
  }
  ErrorSplit split() const {
    if (frames_ <= 0) return {};
    return {root_ / frames_, pose_ / (frames_ * static_cast<double>(joint_sum_.size()))};
  }
  std::vector<double> per_joint() const {
    std::vector<double> v;
    for (double s : joint_sum_) v.push_back(frames_ > 0 ? s / frames_ : 0.0);
    return v;
  }

 private:
  double root_ = 0, pose_ = 0, frames_ = 0;
  std::vector<double> joint_sum_;
};

}  // namespace

TokenizerReport evaluate_tokenizer(Tokenizer& tokenizer, const std::vector<MotionClip>& clips, int64_t window,
                                   int64_t batch_size, bool keep_reconstructions) {
  if (window <= 0) window = 64;
  TokenizerReport report;
  report.clips = static_cast<int64_t>(clips.size());
  report.counts = torch::zeros({tokenizer.codebook_size()}, torch::kDouble);
  std::vector<Window> tiles;
  for (size_t i = 0; i < clips.size(); ++i) {
    const int64_t t = clips[i].num_frames();
    for (int64_t b = 0; b < t; b += window)
      tiles.push_back(Window{static_cast<int64_t>(i), b, std::min(window, t - b)});
  }
  if (tiles.empty()) throw UserError("tokenizer evaluation: no frames to evaluate");

  std::vector<int64_t> joints;
  for (const auto& name : tokenizer.part().joints) joints.push_back(tokenizer.skeleton().require(name));
  const auto joint_idx = torch::tensor(joints, torch::kLong);
  const double metres = tokenizer.skeleton().metres_per_unit;

  torch::NoGradGuard no_grad;
  auto& model = tokenizer.model();
  const bool was_training = model->is_training();
  model->eval();
  metrics::JointErrorAccumulator errors;
  SplitAccumulator split(joints.size()), whole_split(joints.size());
  double rec_sum = 0;
  int64_t rec_n = 0;
  for (size_t start = 0; start < tiles.size(); start += static_cast<size_t>(batch_size)) {
    const std::vector<Window> chunk(tiles.begin() + static_cast<int64_t>(start),
                                    tiles.begin() + static_cast<int64_t>(std::min(tiles.size(), start + batch_size)));
    const ClipBatch batch = make_clip_batch(clips, chunk, window);
    std::vector<torch::Tensor> raws;
    for (const auto& c : batch.clips) raws.push_back(tokenizer.raw_input(c));
    const auto f = tokenizer.features(torch::stack(raws));
    const auto out = model->forward(f.local, batch.mask);
    const auto m = batch.mask.to(torch::kFloat);
    rec_sum += ((out.output - f.global).abs().mean(-1) * m).sum().item<double>();
    rec_n += batch.mask.sum().item<int64_t>();

    // Token counts of real tokens (a token is real when the first frame of its span is).
    const auto token_mask = batch.mask.slice(1, 0, window, tokenizer.factor()).narrow(1, 0, out.ids.size(1));
    report.counts += metrics::code_counts(out.ids.masked_select(token_mask), tokenizer.codebook_size());

    std::vector<torch::Tensor> pred, gt;
    for (size_t r = 0; r < batch.clips.size(); ++r) {
      MotionClip decoded = batch.clips[r];
      tokenizer.apply(decoded, out.output[static_cast<int64_t>(r)], f.anchor[static_cast<int64_t>(r)]);
      pred.push_back(joint_positions(decoded) * metres);
      gt.push_back(joint_positions(batch.clips[r]) * metres);
    }
    const auto full_pred = torch::stack(pred), full_gt = torch::stack(gt);
    errors.add(full_pred.index_select(2, joint_idx), full_gt.index_select(2, joint_idx), batch.mask);
    split.add(full_pred, full_gt, joint_idx, batch.mask);
  }
  // Whole clips, one anchor each.
  metrics::JointErrorAccumulator whole;
  for (const auto& clip : clips) {
    const auto f = tokenizer.features(tokenizer.raw_input(clip).unsqueeze(0));
    const auto mask = torch::ones({1, clip.num_frames()}, torch::kBool);
    const auto out = model->forward(f.local, mask);
    MotionClip decoded = clip;
    tokenizer.apply(decoded, out.output[0], f.anchor[0]);
    const auto full_pred = (joint_positions(decoded) * metres).unsqueeze(0);
    const auto full_gt = (joint_positions(clip) * metres).unsqueeze(0);
    whole.add(full_pred.index_select(2, joint_idx), full_gt.index_select(2, joint_idx), mask);
    whole_split.add(full_pred, full_gt, joint_idx, mask);
    if (keep_reconstructions) report.reconstructions.push_back(std::move(decoded));
  }
  if (was_training) model->train();
  report.errors = errors.mean();
  report.whole = whole.mean();
  report.split = split.split();
  report.whole_split = whole_split.split();
  report.joint_names = tokenizer.part().joints;
  report.joint_mpjpe = split.per_joint();
  report.reconstruction = rec_n > 0 ? rec_sum / static_cast<double>(rec_n) : 0.0;
  report.usage = metrics::code_usage(report.counts);
  report.frames = rec_n;
  return report;
}

}  // namespace ude2::tokenizers
