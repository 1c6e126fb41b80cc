#include "encoders/clip_bpe.h"

#include <zip.h>

#include <algorithm>
#include <cctype>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <torch/torch.h>

#include "core/error.h"
#include "core/fs.h"
#include "io/utf8.h"

namespace ude2::encoders {

namespace {

struct CodeRange {
  uint32_t first, last;
};
struct LowerRun {
  uint32_t first, last;  // code points first, first + stride, ..., last
  int32_t delta;         // lower = cp + delta
  uint32_t stride;
};
#include "encoders/unicode_tables.inc"

template <size_t N>
bool in_ranges(const CodeRange (&table)[N], uint32_t cp) {
  const auto* end = table + N;
  const auto* it = std::upper_bound(table, end, cp, [](uint32_t c, const CodeRange& r) { return c < r.first; });
  return it != table && cp <= (it - 1)->last;
}

bool is_letter(uint32_t cp) { return in_ranges(kLetterRanges, cp); }
bool is_number(uint32_t cp) { return in_ranges(kNumberRanges, cp); }
bool is_space(uint32_t cp) { return in_ranges(kSpaceRanges, cp); }
// str.strip() also strips the information separators U+001C..U+001F (str.isspace), which \s does not match.
bool is_strip_space(uint32_t cp) { return is_space(cp) || (cp >= 0x1C && cp <= 0x1F); }

uint32_t lower_one(uint32_t cp) {
  const auto* end = kLowerRuns + std::size(kLowerRuns);
  const auto* it = std::upper_bound(kLowerRuns, end, cp, [](uint32_t c, const LowerRun& r) { return c < r.first; });
  if (it == kLowerRuns) return cp;
  const LowerRun& r = *(it - 1);
  if (cp > r.last || (cp - r.first) % r.stride != 0) return cp;
  return static_cast<uint32_t>(static_cast<int64_t>(cp) + r.delta);
}

// UTF-8 -> code points; a malformed sequence becomes U+FFFD and decoding resumes at the next byte.
std::vector<uint32_t> decode_utf8(const std::string& s) {
  std::vector<uint32_t> out;
  out.reserve(s.size());
  const auto* p = reinterpret_cast<const unsigned char*>(s.data());
  const size_t n = s.size();
  size_t i = 0;
  while (i < n) {
    const unsigned char c = p[i];
    int len = 0;
    uint32_t cp = 0;
    if (c < 0x80) {
      len = 1, cp = c;
    } else if ((c & 0xE0) == 0xC0) {
      len = 2, cp = c & 0x1F;
    } else if ((c & 0xF0) == 0xE0) {
      len = 3, cp = c & 0x0F;
    } else if ((c & 0xF8) == 0xF0) {
      len = 4, cp = c & 0x07;
    }
    bool ok = len > 0 && i + len <= n;
    for (int k = 1; ok && k < len; ++k) {
      if ((p[i + k] & 0xC0) != 0x80) ok = false;
      else cp = (cp << 6) | (p[i + k] & 0x3F);
    }
    static const uint32_t min_of_len[5] = {0, 0, 0x80, 0x800, 0x10000};
    if (ok && (cp < min_of_len[len] || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF))) ok = false;
    if (!ok) {
      out.push_back(0xFFFD);
      ++i;
    } else {
      out.push_back(cp);
      i += static_cast<size_t>(len);
    }
  }
  return out;
}

std::string encode_utf8(const std::vector<uint32_t>& cps, size_t begin, size_t end) {
  std::string out;
  for (size_t i = begin; i < end; ++i) io::append_utf8(out, cps[i]);
  return out;
}

bool is_cased(uint32_t cp) { return in_ranges(kCasedRanges, cp); }
bool is_case_ignorable(uint32_t cp) { return in_ranges(kCaseIgnorableRanges, cp); }

// Python's str.lower(): one-to-one mappings from the table, U+0130 to "i" + combining dot, and Unicode's
// Final_Sigma rule: capital sigma becomes final sigma after a cased letter and not before one, case-ignorable
// characters (marks, modifiers, apostrophes, ...) skipped on both sides.
std::vector<uint32_t> lower(const std::vector<uint32_t>& in) {
  std::vector<uint32_t> out;
  out.reserve(in.size());
  for (size_t i = 0; i < in.size(); ++i) {
    const uint32_t cp = in[i];
    if (cp == 0x130) {
      out.push_back(0x69);
      out.push_back(0x307);
    } else if (cp == 0x3A3) {
      size_t j = i;
      while (j > 0 && is_case_ignorable(in[j - 1])) --j;
      const bool after_cased = j > 0 && is_cased(in[j - 1]);
      size_t k = i + 1;
      while (k < in.size() && is_case_ignorable(in[k])) ++k;
      const bool before_cased = k < in.size() && is_cased(in[k]);
      out.push_back(after_cased && !before_cased ? 0x3C2 : 0x3C3);
    } else {
      out.push_back(lower_one(cp));
    }
  }
  return out;
}

// Numeric references as Python's html.unescape treats them.
void append_charref(std::vector<uint32_t>& out, uint64_t num) {
  // Windows-1252 code points that HTML5 maps the C1 range to (0 means: keep the number).
  static const uint32_t c1[32] = {0x20AC, 0,      0x201A, 0x0192, 0x201E, 0x2026, 0x2020, 0x2021,
                                  0x02C6, 0x2030, 0x0160, 0x2039, 0x0152, 0,      0x017D, 0,
                                  0,      0x2018, 0x2019, 0x201C, 0x201D, 0x2022, 0x2013, 0x2014,
                                  0x02DC, 0x2122, 0x0161, 0x203A, 0x0153, 0,      0x017E, 0x0178};
  if (num == 0 || (num >= 0xD800 && num <= 0xDFFF) || num > 0x10FFFF) {
    out.push_back(0xFFFD);
  } else if (num == 0x0D) {
    out.push_back(0x0D);
  } else if (num >= 0x80 && num <= 0x9F) {
    out.push_back(c1[num - 0x80] ? c1[num - 0x80] : static_cast<uint32_t>(num));
  } else if ((num >= 0x1 && num <= 0x8) || num == 0xB || (num >= 0xE && num <= 0x1F) || num == 0x7F ||
             (num >= 0xFDD0 && num <= 0xFDEF) || (num & 0xFFFE) == 0xFFFE) {
    // html.unescape drops these invalid code points.
  } else {
    out.push_back(static_cast<uint32_t>(num));
  }
}

struct Entity {
  const char* name;
  uint32_t cp;
  bool legacy;  // also recognised without the ';' (HTML5's legacy entities)
};
const Entity kEntities[] = {
    {"amp", '&', true},        {"lt", '<', true},        {"gt", '>', true},        {"quot", '"', true},
    {"apos", '\'', false},     {"nbsp", 0xA0, true},     {"copy", 0xA9, true},     {"reg", 0xAE, true},
    {"deg", 0xB0, true},       {"times", 0xD7, true},    {"divide", 0xF7, true},   {"eacute", 0xE9, true},
    {"egrave", 0xE8, true},    {"aacute", 0xE1, true},   {"agrave", 0xE0, true},   {"ouml", 0xF6, true},
    {"uuml", 0xFC, true},      {"auml", 0xE4, true},     {"szlig", 0xDF, true},    {"ccedil", 0xE7, true},
    {"hellip", 0x2026, false}, {"mdash", 0x2014, false}, {"ndash", 0x2013, false}, {"lsquo", 0x2018, false},
    {"rsquo", 0x2019, false},  {"ldquo", 0x201C, false}, {"rdquo", 0x201D, false}, {"euro", 0x20AC, false},
    {"trade", 0x2122, false},  {"bull", 0x2022, false},
};

bool is_ascii_alnum(uint32_t c) { return (c >= '0' && c <= '9') || (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z'); }

// One pass of html.unescape over code points.
std::vector<uint32_t> html_unescape(const std::vector<uint32_t>& in) {
  std::vector<uint32_t> out;
  out.reserve(in.size());
  const size_t n = in.size();
  size_t i = 0;
  while (i < n) {
    if (in[i] != '&') {
      out.push_back(in[i++]);
      continue;
    }
    // &#123; &#x7b; (the ';' is optional)
    if (i + 1 < n && in[i + 1] == '#') {
      size_t j = i + 2;
      const bool hex = j < n && (in[j] == 'x' || in[j] == 'X');
      if (hex) ++j;
      const size_t digits_start = j;
      uint64_t num = 0;
      while (j < n &&
             (hex ? std::isxdigit(static_cast<int>(in[j] < 128 ? in[j] : 0)) != 0 : (in[j] >= '0' && in[j] <= '9'))) {
        const uint32_t c = in[j];
        const uint64_t d = c <= '9' ? c - '0' : (c | 0x20) - 'a' + 10;
        num = std::min<uint64_t>(num * (hex ? 16 : 10) + d, 0x7FFFFFFF);
        ++j;
      }
      if (j > digits_start) {
        if (j < n && in[j] == ';') ++j;
        append_charref(out, num);
        i = j;
        continue;
      }
      out.push_back(in[i++]);
      continue;
    }
    // Named: the full name with ';', else the longest legacy name that prefixes it.
    size_t j = i + 1;
    while (j < n && j - i - 1 < 32 && is_ascii_alnum(in[j])) ++j;
    const std::string name = encode_utf8(in, i + 1, j);
    const bool semicolon = j < n && in[j] == ';';
    bool done = false;
    if (semicolon) {
      for (const auto& e : kEntities) {
        if (name == e.name) {
          out.push_back(e.cp);
          i = j + 1;
          done = true;
          break;
        }
      }
    }
    if (!done) {
      size_t best = 0;
      uint32_t best_cp = 0;
      for (const auto& e : kEntities) {
        const size_t len = std::strlen(e.name);
        if (e.legacy && len > best && name.compare(0, len, e.name) == 0) best = len, best_cp = e.cp;
      }
      if (best > 0) {
        out.push_back(best_cp);
        i = i + 1 + best;
        done = true;
      }
    }
    if (!done) out.push_back(in[i++]);
  }
  return out;
}

bool starts_with(const std::vector<uint32_t>& cps, size_t at, const char* ascii) {
  for (size_t k = 0; ascii[k]; ++k) {
    if (at + k >= cps.size() || cps[at + k] != static_cast<unsigned char>(ascii[k])) return false;
  }
  return true;
}

uint32_t read_le(const std::string& s, size_t at, int bytes) {
  uint32_t v = 0;
  for (int k = bytes - 1; k >= 0; --k) v = (v << 8) | static_cast<unsigned char>(s[at + static_cast<size_t>(k)]);
  return v;
}
void put_le(std::string& s, uint32_t v, int bytes) {
  for (int k = 0; k < bytes; ++k) s += static_cast<char>((v >> (8 * k)) & 0xFF);
}

}  // namespace

std::string read_gzip(const std::string& path) {
  const std::string gz = fs::read_file(path);
  auto fail = [&](const std::string& what) -> void { throw UserError(file_error(path, what)); };
  if (gz.size() < 18 || static_cast<unsigned char>(gz[0]) != 0x1F || static_cast<unsigned char>(gz[1]) != 0x8B)
    fail("not a gzip file (no 1f 8b magic)");
  if (gz[2] != 8) fail("gzip compression method " + std::to_string(static_cast<int>(gz[2])) + " is not deflate");
  const auto flags = static_cast<unsigned char>(gz[3]);
  size_t pos = 10;
  if (flags & 0x04) pos += 2 + read_le(gz, pos, 2);            // FEXTRA
  if (flags & 0x08) pos = gz.find('\0', pos) + 1;              // FNAME
  if (flags & 0x10 && pos != 0) pos = gz.find('\0', pos) + 1;  // FCOMMENT
  if (flags & 0x02 && pos != 0) pos += 2;                      // FHCRC
  if (pos == 0 || pos + 8 > gz.size()) fail("truncated gzip header");
  const uint32_t crc = read_le(gz, gz.size() - 8, 4);
  const uint32_t size = read_le(gz, gz.size() - 4, 4);
  const auto compressed = static_cast<uint32_t>(gz.size() - 8 - pos);
  // The output is allocated from the trailer's claim: hold it to what the stream can inflate to.
  if (static_cast<uint64_t>(size) > static_cast<uint64_t>(compressed) * 1032 + 64)
    fail("the gzip trailer claims " + std::to_string(size) + " bytes from " + std::to_string(compressed) +
         " compressed (deflate inflates at most 1032:1): corrupt or truncated");
  // The gzip member is one raw deflate stream with its CRC-32 and length in the trailer: exactly what a
  // zip entry holds. Wrap it as a one-entry zip in memory and let libzip (already linked) inflate and verify it.
  const std::string name = "x";
  std::string zip;
  auto entry_fields = [&] {
    put_le(zip, 20, 2);    // version needed: 2.0 (deflate)
    put_le(zip, 0, 2);     // flags
    put_le(zip, 8, 2);     // method: deflate
    put_le(zip, 0, 2);     // time
    put_le(zip, 0x21, 2);  // date: 1980-01-01
    put_le(zip, crc, 4);
    put_le(zip, compressed, 4);
    put_le(zip, size, 4);
    put_le(zip, static_cast<uint32_t>(name.size()), 2);
    put_le(zip, 0, 2);  // extra length
  };
  put_le(zip, 0x04034B50, 4);
  entry_fields();
  zip += name;
  zip.append(gz, pos, compressed);
  const auto directory_offset = static_cast<uint32_t>(zip.size());
  put_le(zip, 0x02014B50, 4);
  put_le(zip, 20, 2);  // made by
  entry_fields();
  put_le(zip, 0, 2);  // comment length
  put_le(zip, 0, 2);  // disk
  put_le(zip, 0, 2);  // internal attributes
  put_le(zip, 0, 4);  // external attributes
  put_le(zip, 0, 4);  // local header offset
  zip += name;
  const auto directory_size = static_cast<uint32_t>(zip.size() - directory_offset);
  put_le(zip, 0x06054B50, 4);
  put_le(zip, 0, 2);
  put_le(zip, 0, 2);
  put_le(zip, 1, 2);
  put_le(zip, 1, 2);
  put_le(zip, directory_size, 4);
  put_le(zip, directory_offset, 4);
  put_le(zip, 0, 2);

  zip_error_t error;
  zip_error_init(&error);
  zip_source_t* source = zip_source_buffer_create(zip.data(), zip.size(), 0, &error);
  if (!source) fail(std::string("cannot read the gzip stream: ") + zip_error_strerror(&error));
  zip_t* archive = zip_open_from_source(source, ZIP_RDONLY, &error);
  if (!archive) {
    zip_source_free(source);
    const std::string msg = zip_error_strerror(&error);
    zip_error_fini(&error);
    fail("cannot read the gzip stream: " + msg);
  }
  std::string out(size, '\0');
  zip_file_t* file = zip_fopen_index(archive, 0, 0);
  bool ok = file != nullptr;
  std::string msg = ok ? "" : zip_strerror(archive);
  if (ok) {
    const zip_int64_t got = zip_fread(file, out.data(), out.size());
    char probe = 0;
    // Reading past the end makes libzip check the CRC-32.
    const zip_int64_t extra = got == static_cast<zip_int64_t>(out.size()) ? zip_fread(file, &probe, 1) : 0;
    if (got != static_cast<zip_int64_t>(out.size()) || extra != 0) {
      ok = false;
      msg = got < 0 || extra < 0 ? zip_file_strerror(file) : "inflated size differs from the gzip trailer";
    }
    zip_fclose(file);
  }
  zip_discard(archive);
  zip_error_fini(&error);
  if (!ok) fail("corrupt gzip data (" + msg + "; only single-member gzip files are supported)");
  return out;
}

std::string clip_clean(const std::string& text) {
  std::vector<uint32_t> cps = html_unescape(html_unescape(decode_utf8(text)));
  // strip, collapse \s+ to one space, strip again, lower-case.
  std::vector<uint32_t> collapsed;
  collapsed.reserve(cps.size());
  size_t begin = 0, end = cps.size();
  while (begin < end && is_strip_space(cps[begin])) ++begin;
  while (end > begin && is_strip_space(cps[end - 1])) --end;
  for (size_t i = begin; i < end; ++i) {
    if (is_space(cps[i])) {
      if (collapsed.empty() || collapsed.back() != ' ') collapsed.push_back(' ');
      while (i + 1 < end && is_space(cps[i + 1])) ++i;
    } else {
      collapsed.push_back(cps[i]);
    }
  }
  while (!collapsed.empty() && collapsed.back() == ' ') collapsed.pop_back();
  while (!collapsed.empty() && collapsed.front() == ' ') collapsed.erase(collapsed.begin());
  const auto low = lower(collapsed);
  return encode_utf8(low, 0, low.size());
}

std::vector<std::string> clip_pre_tokenize(const std::string& cleaned) {
  const std::vector<uint32_t> cps = decode_utf8(cleaned);
  std::vector<std::string> pieces;
  static const char* const kSpecials[] = {"<|startoftext|>", "<|endoftext|>"};
  static const char* const kContractions[] = {"'s", "'t", "'re", "'ve", "'m", "'ll", "'d"};
  const size_t n = cps.size();
  size_t i = 0;
  while (i < n) {
    size_t end = i;
    // The alternatives in the pattern's order; the first that matches at i wins.
    for (const char* s : kSpecials)
      if (end == i && starts_with(cps, i, s)) end = i + std::strlen(s);
    for (const char* s : kContractions)
      if (end == i && starts_with(cps, i, s)) end = i + std::strlen(s);
    if (end == i && is_letter(cps[i])) {
      while (end < n && is_letter(cps[end])) ++end;
    }
    if (end == i && is_number(cps[i])) end = i + 1;
    if (end == i && !is_space(cps[i])) {
      while (end < n && !is_space(cps[end]) && !is_letter(cps[end]) && !is_number(cps[end])) ++end;
    }
    if (end == i) {  // whitespace: no alternative matches here
      ++i;
      continue;
    }
    pieces.push_back(encode_utf8(cps, i, end));
    i = end;
  }
  return pieces;
}

std::string default_clip_vocab() {
  std::vector<std::string> candidates;
  if (const char* env = std::getenv("UDE2_CLIP_VOCAB"); env && *env) candidates.emplace_back(env);
  candidates.emplace_back("data/clip/bpe_simple_vocab_16e6.txt.gz");
  candidates.emplace_back("../shared/data/clip/bpe_simple_vocab_16e6.txt.gz");
  std::string tried;
  for (const auto& c : candidates) {
    if (fs::exists(c)) return c;
    tried += (tried.empty() ? "" : ", ") + c;
  }
  throw UserError("CLIP BPE vocabulary not found (looked for " + tried +
                  "); name it with --vocab / \"vocab\" or set UDE2_CLIP_VOCAB");
}

ClipTokenizer::ClipTokenizer(const std::string& vocab_path) : path_(vocab_path) {
  // CLIP's bytes_to_unicode: printable Latin-1 bytes stand for themselves, the other 68 bytes take
  // U+0100.. in byte order. The first 256 ids follow that list's order.
  std::vector<int> order;
  for (int b = '!'; b <= '~'; ++b) order.push_back(b);
  for (int b = 0xA1; b <= 0xAC; ++b) order.push_back(b);
  for (int b = 0xAE; b <= 0xFF; ++b) order.push_back(b);
  std::vector<bool> printable(256, false);
  for (int b : order) printable[static_cast<size_t>(b)] = true;
  uint32_t next = 256;
  for (int b = 0; b < 256; ++b) {
    const uint32_t cp = printable[static_cast<size_t>(b)] ? static_cast<uint32_t>(b) : next++;
    io::append_utf8(byte_to_unicode_[b], cp);
    unicode_to_byte_[cp] = static_cast<uint8_t>(b);
    if (!printable[static_cast<size_t>(b)]) order.push_back(b);
  }
  for (int b : order) vocab_.push_back(byte_to_unicode_[b]);
  for (int b : order) vocab_.push_back(byte_to_unicode_[b] + "</w>");

  const std::string text = read_gzip(vocab_path);
  // Line 0 is a header; CLIP uses lines 1 .. 48894 (49152 - 256 - 2 merges).
  const int64_t merges = kStartOfText - 512;
  size_t pos = text.find('\n');
  for (int64_t k = 0; k < merges; ++k) {
    if (pos == std::string::npos) {
      throw UserError(file_error(vocab_path, "has " + std::to_string(k) + " merges, CLIP's vocabulary has " +
                                                 std::to_string(merges)));
    }
    const size_t start = pos + 1;
    pos = text.find('\n', start);
    const std::string line = text.substr(start, (pos == std::string::npos ? text.size() : pos) - start);
    const size_t space = line.find(' ');
    if (space == std::string::npos || space == 0 || space + 1 >= line.size() ||
        line.find(' ', space + 1) != std::string::npos) {
      throw UserError(file_error(vocab_path, "line " + std::to_string(k + 2) + " " + quote(line) +
                                                 " is not a merge \"left right\""));
    }
    ranks_.emplace(line, static_cast<int32_t>(k));
    vocab_.push_back(line.substr(0, space) + line.substr(space + 1));
  }
  vocab_.emplace_back("<|startoftext|>");
  vocab_.emplace_back("<|endoftext|>");
  for (size_t id = 0; id < vocab_.size(); ++id) ids_.emplace(vocab_[id], static_cast<int64_t>(id));
}

std::vector<int64_t> ClipTokenizer::bpe(const std::string& piece) const {
  {
    std::lock_guard<std::mutex> lock(cache_mutex_);
    if (auto it = cache_.find(piece); it != cache_.end()) return it->second;
  }
  std::vector<int64_t> ids;
  if (piece == "<|startoftext|>") {
    ids = {kStartOfText};
  } else if (piece == "<|endoftext|>") {
    ids = {kEndOfText};
  } else {
    // Symbols: one per byte (in CLIP's alphabet), the last one marked as the end of a word.
    std::vector<std::string> word;
    for (unsigned char c : piece) word.push_back(byte_to_unicode_[c]);
    if (word.empty()) return {};
    word.back() += "</w>";
    while (word.size() > 1) {
      int32_t best = std::numeric_limits<int32_t>::max();
      size_t best_at = 0;
      for (size_t k = 0; k + 1 < word.size(); ++k) {
        auto it = ranks_.find(word[k] + " " + word[k + 1]);
        if (it != ranks_.end() && it->second < best) best = it->second, best_at = k;
      }
      if (best == std::numeric_limits<int32_t>::max()) break;
      const std::string left = word[best_at], right = word[best_at + 1];
      std::vector<std::string> merged;
      merged.reserve(word.size());
      for (size_t k = 0; k < word.size();) {
        if (k + 1 < word.size() && word[k] == left && word[k + 1] == right) {
          merged.push_back(left + right);
          k += 2;
        } else {
          merged.push_back(word[k]);
          k += 1;
        }
      }
      word.swap(merged);
    }
    for (const auto& w : word) ids.push_back(ids_.at(w));
  }
  std::lock_guard<std::mutex> lock(cache_mutex_);
  if (cache_.size() > 200000) cache_.clear();
  cache_.emplace(piece, ids);
  return ids;
}

std::vector<int64_t> ClipTokenizer::encode(const std::string& text) const {
  std::vector<int64_t> out;
  for (const auto& piece : clip_pre_tokenize(clip_clean(text))) {
    const auto ids = bpe(piece);
    out.insert(out.end(), ids.begin(), ids.end());
  }
  return out;
}

std::vector<int64_t> ClipTokenizer::tokenize(const std::string& text, int64_t context_length) const {
  if (context_length < 2) throw UserError("CLIP context length must be >= 2, got " + std::to_string(context_length));
  std::vector<int64_t> ids{kStartOfText};
  const auto body = encode(text);
  ids.insert(ids.end(), body.begin(), body.end());
  ids.push_back(kEndOfText);
  if (static_cast<int64_t>(ids.size()) > context_length) {
    ids.resize(static_cast<size_t>(context_length));
    ids.back() = kEndOfText;
  }
  ids.resize(static_cast<size_t>(context_length), 0);
  return ids;
}

torch::Tensor ClipTokenizer::tokenize_batch(const std::vector<std::string>& texts, int64_t context_length) const {
  auto out = torch::zeros({static_cast<int64_t>(texts.size()), context_length}, torch::kInt64);
  auto a = out.accessor<int64_t, 2>();
  for (size_t b = 0; b < texts.size(); ++b) {
    const auto ids = tokenize(texts[b], context_length);
    for (int64_t t = 0; t < context_length; ++t) a[static_cast<int64_t>(b)][t] = ids[static_cast<size_t>(t)];
  }
  return out;
}

const std::string& ClipTokenizer::token(int64_t id) const {
  if (id < 0 || id >= static_cast<int64_t>(vocab_.size()))
    throw UserError("CLIP token id " + std::to_string(id) + " is out of range 0.." + std::to_string(vocab_.size() - 1));
  return vocab_[static_cast<size_t>(id)];
}

std::string ClipTokenizer::decode(const std::vector<int64_t>& ids) const {
  std::string joined;
  for (int64_t id : ids) {
    if (id == kStartOfText) continue;
    if (id == kEndOfText) break;  // what follows is padding
    joined += token(id);
  }
  // Back from CLIP's byte alphabet to bytes; "</w>" ends a word.
  std::string out;
  const auto cps = decode_utf8(joined);
  for (size_t i = 0; i < cps.size(); ++i) {
    if (starts_with(cps, i, "</w>")) {
      out += ' ';
      i += 3;
      continue;
    }
    auto it = unicode_to_byte_.find(cps[i]);
    if (it != unicode_to_byte_.end()) out += static_cast<char>(it->second);
  }
  while (!out.empty() && out.back() == ' ') out.pop_back();
  return out;
}

}  // namespace ude2::encoders
