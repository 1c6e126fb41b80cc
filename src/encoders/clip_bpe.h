// CLIP's byte-level BPE tokenizer, exact: the same ids as OpenAI CLIP's simple_tokenizer.py for the same text.
//
// Steps (CLIP's order): HTML entities unescaped twice, whitespace runs collapsed to one space and the ends
// stripped, lower-cased (Python's str.lower), split by CLIP's pre-tokenizer pattern
//   <|startoftext|>|<|endoftext|>|'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+
// (implemented by hand on UTF-8 code points with Unicode class tables generated from Python's `regex`
// module, the engine CLIP uses), each piece mapped byte by byte to CLIP's printable byte alphabet, then
// merged by the 48894 ranked merges of bpe_simple_vocab_16e6.txt.gz.
//
// Differences from CLIP, documented: CLIP first runs ftfy.fix_text (mojibake repair + NFC normalisation);
// this does not, so text must already be valid NFC UTF-8 (what any caption file is in practice). Invalid
// UTF-8 bytes are taken as U+FFFD. html.unescape knows ~2000 named entities; this knows the common ones
// (amp lt gt quot apos nbsp and about twenty more) and every numeric reference.
#pragma once

#include <cstdint>
#include <mutex>
#include <string>
#include <unordered_map>
#include <vector>

#include <torch/types.h>

namespace ude2::encoders {

// The whole content of a single-member gzip file; UserError naming the path when it is not one.
std::string read_gzip(const std::string& path);

// CLIP's text clean-up: html-unescape twice, collapse whitespace, strip, lower-case.
std::string clip_clean(const std::string& text);
// CLIP's pre-tokenizer split of an already cleaned text (UTF-8 pieces, whitespace dropped).
std::vector<std::string> clip_pre_tokenize(const std::string& cleaned);

// Where the vocabulary is looked for when none is named: $UDE2_CLIP_VOCAB, data/clip/ and
// ../shared/data/clip/ (relative to the working directory). UserError listing them when none exists.
std::string default_clip_vocab();

class ClipTokenizer {
 public:
  static constexpr int64_t kStartOfText = 49406;
  static constexpr int64_t kEndOfText = 49407;
  static constexpr int64_t kContextLength = 77;
  static constexpr int64_t kVocabSize = 49408;

  // Read the merges (bpe_simple_vocab_16e6.txt.gz); UserError naming the file when it is not CLIP's.
  explicit ClipTokenizer(const std::string& vocab_path);

  // BPE ids of the cleaned text, without start/end of text.
  std::vector<int64_t> encode(const std::string& text) const;
  // clip.tokenize(text, context_length, truncate=True): [49406, ids..., 49407] padded with 0 to `context_length`;
  // longer input is cut to `context_length` ids with 49407 kept as the last one.
  std::vector<int64_t> tokenize(const std::string& text, int64_t context_length = kContextLength) const;
  // A batch: [B, context_length] int64.
  torch::Tensor tokenize_batch(const std::vector<std::string>& texts, int64_t context_length = kContextLength) const;
  // The token string of an id in CLIP's byte alphabet ("photo</w>"); UserError for an id out of range.
  const std::string& token(int64_t id) const;
  // Text of ids up to the first end of text (start dropped, "</w>" becomes a space), as CLIP's decode.
  std::string decode(const std::vector<int64_t>& ids) const;
  const std::string& path() const { return path_; }

 private:
  std::vector<int64_t> bpe(const std::string& piece) const;

  std::string path_;
  std::string byte_to_unicode_[256];                       // byte -> its printable stand-in (UTF-8)
  std::unordered_map<uint32_t, uint8_t> unicode_to_byte_;  // and back (code point -> byte)
  std::vector<std::string> vocab_;                         // id -> token
  std::unordered_map<std::string, int64_t> ids_;           // token -> id
  std::unordered_map<std::string, int32_t> ranks_;         // "left right" -> merge rank
  mutable std::mutex cache_mutex_;
  mutable std::unordered_map<std::string, std::vector<int64_t>> cache_;  // piece -> ids
};

}  // namespace ude2::encoders
