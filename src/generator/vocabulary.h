// Motion-token vocabularies of the generator (paper section 3.2, "Separate Motion Vocabulary"): one per
// (body part, domain), each the K codes of that pair's tokenizer followed by three special tokens:
//   ids 0 .. K-1 motion codes, K = SOS (start of sequence), K+1 = EOS (end), K+2 = PAD.
// Vocabularies never share ids across parts or domains; a head decoder predicts over its own K + 3 ids.
#pragma once

#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include <torch/types.h>

namespace ude2::generator {

// The key of a (part, domain) head: "torso/text".
std::string head_key(const std::string& part, const std::string& domain);

// Decoder input and next-token target of a padded batch (teacher forcing).
struct TeacherForcing {
  torch::Tensor input;   // [B, T] int64: SOS x_1 .. x_{n-1} (x_n too when EOS is appended), PAD after
  torch::Tensor target;  // [B, T] int64: x_1 .. x_n (EOS), PAD after; PAD is ignored by the loss
};

struct Vocabulary {
  int64_t codebook_size = 0;  // K: motion codes of this (part, domain)

  int64_t sos() const { return codebook_size; }
  int64_t eos() const { return codebook_size + 1; }
  int64_t pad() const { return codebook_size + 2; }
  int64_t size() const { return codebook_size + 3; }  // K + 3 ids a head predicts over
  bool is_motion(int64_t id) const { return id >= 0 && id < codebook_size; }
  bool is_special(int64_t id) const { return id >= codebook_size && id < size(); }

  // Motion ids [T] -> [T + 2] (SOS ids EOS), or [T + 1] (SOS ids) without EOS (a window cut out of a longer
  // clip does not end there). UserError naming the position and value for an id outside [0, K).
  torch::Tensor wrap(const torch::Tensor& ids, bool add_eos = true) const;
  // Sequences [T_b] -> [B, T] padded with PAD; T = the longest (length < 0) or `length` (UserError if a
  // sequence is longer).
  torch::Tensor pad_batch(const std::vector<torch::Tensor>& sequences, int64_t length = -1) const;
  // Motion ids per sample -> wrapped, padded, and split into decoder input and target (shifted by one).
  TeacherForcing teacher_forcing(const std::vector<torch::Tensor>& ids, bool add_eos = true) const;
  // Token corruption (data.input_noise): a copy of a CPU int64 decoder input [B, T] in which each motion id is
  // replaced, with probability p, by a motion code drawn uniformly from [0, K) (it may draw the same code);
  // SOS, EOS and PAD are kept. One uniform per element, in row-major order, from `rng`.
  torch::Tensor corrupt(const torch::Tensor& input, double p, std::mt19937_64& rng) const;
  // The motion ids of one row [T] (a generated or wrapped sequence): SOS and PAD dropped, everything from the
  // first EOS on dropped. UserError for an id outside [0, K + 3).
  torch::Tensor strip(const torch::Tensor& row) const;
};

}  // namespace ude2::generator
