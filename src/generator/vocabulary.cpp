#include "generator/vocabulary.h"

#include <algorithm>

#include <torch/torch.h>

#include "core/error.h"

namespace ude2::generator {

std::string head_key(const std::string& part, const std::string& domain) { return part + "/" + domain; }

namespace {

torch::Tensor as_ids(const torch::Tensor& ids, const char* what) {
  if (!ids.defined() || ids.dim() != 1)
    throw UserError(std::string(what) + ": expected a 1-D tensor of token ids, got " +
                    (ids.defined() ? std::to_string(ids.dim()) + "-D" : std::string("none")));
  return ids.to(torch::kCPU, torch::kLong).contiguous();
}

}  // namespace

torch::Tensor Vocabulary::wrap(const torch::Tensor& ids, bool add_eos) const {
  const auto x = as_ids(ids, "vocabulary.wrap");
  const int64_t* p = x.data_ptr<int64_t>();
  for (int64_t i = 0; i < x.numel(); ++i)
    if (!is_motion(p[i]))
      throw UserError("vocabulary.wrap: id " + std::to_string(p[i]) + " at position " + std::to_string(i) +
                      " is not a motion code of a vocabulary with K = " + std::to_string(codebook_size) +
                      " (expected 0 .. " + std::to_string(codebook_size - 1) + ")");
  std::vector<torch::Tensor> parts{torch::full({1}, sos(), torch::kLong), x};
  if (add_eos) parts.push_back(torch::full({1}, eos(), torch::kLong));
  return torch::cat(parts);
}

torch::Tensor Vocabulary::pad_batch(const std::vector<torch::Tensor>& sequences, int64_t length) const {
  if (sequences.empty()) throw UserError("vocabulary.pad_batch: no sequences");
  int64_t longest = 0;
  for (const auto& s : sequences) longest = std::max(longest, as_ids(s, "vocabulary.pad_batch").numel());
  if (length >= 0 && longest > length)
    throw UserError("vocabulary.pad_batch: a sequence has " + std::to_string(longest) +
                    " tokens, more than the padded length " + std::to_string(length));
  const int64_t t = length >= 0 ? length : longest;
  auto out = torch::full({static_cast<int64_t>(sequences.size()), t}, pad(), torch::kLong);
  for (size_t b = 0; b < sequences.size(); ++b) {
    const auto s = as_ids(sequences[b], "vocabulary.pad_batch");
    if (s.numel() > 0) out[static_cast<int64_t>(b)].narrow(0, 0, s.numel()).copy_(s);
  }
  return out;
}

TeacherForcing Vocabulary::teacher_forcing(const std::vector<torch::Tensor>& ids, bool add_eos) const {
  std::vector<torch::Tensor> wrapped;
  wrapped.reserve(ids.size());
  for (const auto& x : ids) wrapped.push_back(wrap(x, add_eos));
  const auto padded = pad_batch(wrapped);
  const int64_t t = padded.size(1) - 1;
  TeacherForcing out;
  out.input = padded.narrow(1, 0, t).clone();
  out.target = padded.narrow(1, 1, t).clone();
  // The input at a sequence's last position (its EOS, or its last code without EOS) predicts nothing: PAD it.
  out.input.masked_fill_(out.target == pad(), pad());
  return out;
}

torch::Tensor Vocabulary::corrupt(const torch::Tensor& input, double p, std::mt19937_64& rng) const {
  if (!(p >= 0.0 && p <= 1.0)) throw UserError("vocabulary.corrupt: p must be in [0, 1], got " + std::to_string(p));
  auto out = input.to(torch::kCPU, torch::kLong).contiguous().clone();
  int64_t* x = out.data_ptr<int64_t>();
  std::uniform_real_distribution<double> coin(0.0, 1.0);
  std::uniform_int_distribution<int64_t> code(0, codebook_size - 1);
  for (int64_t i = 0; i < out.numel(); ++i) {
    const bool hit = coin(rng) < p;  // drawn for every element, so the stream does not depend on the ids
    if (hit && is_motion(x[i])) x[i] = code(rng);
  }
  return out;
}

torch::Tensor Vocabulary::strip(const torch::Tensor& row) const {
  const auto x = as_ids(row, "vocabulary.strip");
  const int64_t* p = x.data_ptr<int64_t>();
  std::vector<int64_t> kept;
  for (int64_t i = 0; i < x.numel(); ++i) {
    if (p[i] < 0 || p[i] >= size())
      throw UserError("vocabulary.strip: id " + std::to_string(p[i]) + " at position " + std::to_string(i) +
                      " is outside the vocabulary (0 .. " + std::to_string(size() - 1) + ")");
    if (p[i] == eos()) break;
    if (is_motion(p[i])) kept.push_back(p[i]);
  }
  return torch::tensor(kept, torch::kLong);
}

}  // namespace ude2::generator
