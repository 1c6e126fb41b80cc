// Word-level tokenizer for the built-in text encoder: a vocabulary of the words of the training captions,
// saved as a text file beside the model and loaded with it.
//
// Words: the text is lower-cased (ASCII) and split into runs of letters, digits and word-internal
// apostrophes ("don't" is one word, "walks," is "walks"); every other character separates words. Bytes
// >= 0x80 count as letters, so UTF-8 words stay whole.
#pragma once

#include <cstdint>
#include <string>
#include <unordered_map>
#include <vector>

#include <torch/types.h>

namespace ude2::encoders {

struct WordVocabOptions {
  int64_t min_count = 1;  // a word must occur this often in the training captions to get its own id
  int64_t max_size = 0;   // keep at most this many words, the most frequent first (0: all)
};

class WordTokenizer {
 public:
  static constexpr int64_t kPad = 0;  // padding (masked out)
  static constexpr int64_t kUnk = 1;  // a word not in the vocabulary
  static constexpr int64_t kBos = 2;  // start of a caption
  static constexpr int64_t kEos = 3;  // end of a caption
  static constexpr int64_t kSpecials = 4;

  WordTokenizer() = default;
  // Vocabulary of `captions` ordered by count (descending), ties alphabetically.
  static WordTokenizer build(const std::vector<std::string>& captions, const WordVocabOptions& options = {});
  // File format: first line "ude2-word-vocab 1", then one "word<TAB>count" per line, in id order from 4.
  static WordTokenizer load(const std::string& path);
  void save(const std::string& path) const;  // atomic

  static std::vector<std::string> split(const std::string& text);
  // [kBos, ids..., kEos], cut to `max_length` (kEos kept last) when max_length > 0.
  std::vector<int64_t> encode(const std::string& text, int64_t max_length = 0) const;
  // A padded batch: ids [B, L] int64 (L = longest, at most max_length) and mask [B, L] bool (true = real).
  struct Batch {
    torch::Tensor ids;
    torch::Tensor mask;
  };
  Batch encode_batch(const std::vector<std::string>& texts, int64_t max_length = 0) const;
  int64_t size() const { return kSpecials + static_cast<int64_t>(words_.size()); }
  const std::string& word(int64_t id) const;  // "<pad>", "<unk>", "<bos>", "<eos>" for the specials
  int64_t id(const std::string& word) const;  // kUnk when absent

 private:
  std::vector<std::string> words_;  // id - kSpecials -> word
  std::vector<int64_t> counts_;     // training count of each word
  std::unordered_map<std::string, int64_t> ids_;
};

}  // namespace ude2::encoders
