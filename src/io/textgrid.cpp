#include "io/textgrid.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>

#include "core/error.h"
#include "core/fs.h"
#include "io/utf8.h"

namespace ude2::io {

namespace {

[[noreturn]] void fail(const std::string& path, int line, const std::string& what) {
  throw UserError(path + ": line " + std::to_string(line) + ": " + what);
}

// Praat writes UTF-16 (with a BOM) whenever a label is not ASCII; everything else here works on UTF-8.
std::string to_utf8(const std::string& bytes, const std::string& path) {
  auto u8 = [&](size_t i) { return static_cast<unsigned char>(bytes[i]); };
  if (bytes.size() >= 3 && u8(0) == 0xEF && u8(1) == 0xBB && u8(2) == 0xBF) return bytes.substr(3);
  bool little = false, utf16 = false;
  size_t start = 0;
  if (bytes.size() >= 2 && u8(0) == 0xFF && u8(1) == 0xFE) {
    utf16 = little = true;
    start = 2;
  } else if (bytes.size() >= 2 && u8(0) == 0xFE && u8(1) == 0xFF) {
    utf16 = true;
    start = 2;
  } else if (bytes.size() >= 2 && u8(0) != 0 && u8(1) == 0) {  // BOM-less UTF-16 LE ("F\0i\0...")
    utf16 = little = true;
  } else if (bytes.size() >= 2 && u8(0) == 0 && u8(1) != 0) {
    utf16 = true;
  }
  if (!utf16) return bytes;
  if ((bytes.size() - start) % 2 != 0) fail(path, 1, "UTF-16 file has an odd number of bytes (truncated?)");
  std::string out;
  out.reserve((bytes.size() - start) / 2);
  int line = 1;
  for (size_t i = start; i + 1 < bytes.size(); i += 2) {
    uint32_t unit = little ? (u8(i) | u8(i + 1) << 8) : (u8(i) << 8 | u8(i + 1));
    if (unit == '\n') ++line;
    if (unit >= 0xD800 && unit < 0xDC00) {
      if (i + 3 >= bytes.size()) fail(path, line, "UTF-16 file ends inside a surrogate pair");
      const uint32_t low = little ? (u8(i + 2) | u8(i + 3) << 8) : (u8(i + 2) << 8 | u8(i + 3));
      if (low < 0xDC00 || low >= 0xE000) fail(path, line, "invalid UTF-16 surrogate pair");
      unit = 0x10000 + ((unit - 0xD800) << 10) + (low - 0xDC00);
      i += 2;
    } else if (unit >= 0xDC00 && unit < 0xE000) {
      fail(path, line, "invalid UTF-16 (a lone low surrogate)");
    }
    append_utf8(out, unit);
  }
  return out;
}

// Both text formats are the same sequence of values once the long format's labels ("xmin =",
// "intervals [3]:", "tiers?") are dropped; the tokenizer keeps only strings, numbers and <flags>.
struct Token {
  enum class Kind { string, number, flag, end };
  Kind kind = Kind::end;
  std::string text;
  double number = 0;
  int line = 0;
};

class Tokenizer {
 public:
  Tokenizer(const std::string& text, const std::string& path) : s_(text), path_(path) {}

  Token next() {
    while (pos_ < s_.size()) {
      const char c = s_[pos_];
      if (c == '\n') {
        ++line_;
        ++pos_;
      } else if (std::isspace(static_cast<unsigned char>(c))) {
        ++pos_;
      } else if (c == '"') {
        return read_string();
      } else if (c == '!') {  // Praat comment, to the end of the line
        while (pos_ < s_.size() && s_[pos_] != '\n') ++pos_;
      } else if (c == '<') {
        const size_t end = s_.find('>', pos_);
        if (end == std::string::npos) fail(path_, line_, "unterminated <flag>");
        Token t{Token::Kind::flag, s_.substr(pos_, end - pos_ + 1), 0, line_};
        pos_ = end + 1;
        return t;
      } else if (c == '[') {  // "item [1]:", "intervals [3]:": the index is implied by order
        const size_t end = s_.find(']', pos_);
        if (end == std::string::npos || s_.find('\n', pos_) < end) fail(path_, line_, "unterminated '['");
        pos_ = end + 1;
      } else if (std::isdigit(static_cast<unsigned char>(c)) || c == '-' || c == '+' || c == '.') {
        return read_number();
      } else if (std::isalpha(static_cast<unsigned char>(c)) || c == '_') {
        // A label word ("xmin", "intervals"): skipped whole, digits included, so "x1" is not a number.
        while (pos_ < s_.size() && (std::isalnum(static_cast<unsigned char>(s_[pos_])) || s_[pos_] == '_')) ++pos_;
      } else if (c == '=' || c == ':' || c == '?') {
        ++pos_;
      } else {
        fail(path_, line_, std::string("unexpected character '") + c + "'");
      }
    }
    return Token{Token::Kind::end, "", 0, line_};
  }

 private:
  Token read_string() {
    const int start_line = line_;
    std::string v;
    ++pos_;
    while (true) {
      if (pos_ >= s_.size()) fail(path_, start_line, "unterminated string (a '\"' is missing)");
      const char c = s_[pos_++];
      if (c == '"') {
        if (pos_ < s_.size() && s_[pos_] == '"') {  // "" is an escaped quote
          v += '"';
          ++pos_;
          continue;
        }
        break;
      }
      if (c == '\n') ++line_;
      v += c;
    }
    return Token{Token::Kind::string, v, 0, start_line};
  }

  Token read_number() {
    const size_t start = pos_;
    while (pos_ < s_.size() && (std::isalnum(static_cast<unsigned char>(s_[pos_])) || s_[pos_] == '.' ||
                                s_[pos_] == '-' || s_[pos_] == '+')) {
      ++pos_;
    }
    const std::string text = s_.substr(start, pos_ - start);
    char* end = nullptr;
    const double v = std::strtod(text.c_str(), &end);
    if (end != text.c_str() + text.size() || !std::isfinite(v)) {
      fail(path_, line_, "'" + text + "' is not a number");
    }
    return Token{Token::Kind::number, text, v, line_};
  }

  const std::string& s_;
  const std::string& path_;
  size_t pos_ = 0;
  int line_ = 1;
};

class Parser {
 public:
  Parser(const std::string& text, const std::string& path) : tok_(text, path), path_(path) {}

  TextGrid parse() {
    TextGrid tg;
    tg.path = path_;
    const Token file_type = next();
    if (file_type.kind != Token::Kind::string ||
        (file_type.text != "ooTextFile" && file_type.text != "ooTextFile short")) {
      fail(path_, file_type.line,
           "not a Praat TextGrid text file (expected File type = \"ooTextFile\", found " + describe(file_type) + ")");
    }
    const Token cls = next();
    if (cls.kind != Token::Kind::string || cls.text != "TextGrid") {
      fail(path_, cls.line, "expected Object class = \"TextGrid\", found " + describe(cls));
    }
    tg.xmin = number("the TextGrid's xmin");
    tg.xmax = number("the TextGrid's xmax");
    const Token flag = next();
    if (flag.kind != Token::Kind::flag || (flag.text != "<exists>" && flag.text != "<absent>")) {
      fail(path_, flag.line, "expected tiers? <exists> or <absent>, found " + describe(flag));
    }
    if (flag.text == "<absent>") return tg;
    const int64_t n_tiers = count("the number of tiers");
    for (int64_t t = 0; t < n_tiers; ++t) tg.tiers.push_back(tier(t + 1));
    const Token rest = next();
    if (rest.kind != Token::Kind::end) {
      fail(path_, rest.line,
           "unexpected " + describe(rest) + " after the last of " + std::to_string(n_tiers) + " tiers");
    }
    return tg;
  }

 private:
  Token next() { return tok_.next(); }

  static std::string describe(const Token& t) {
    switch (t.kind) {
      case Token::Kind::string: return "string \"" + t.text + "\"";
      case Token::Kind::number: return "number " + t.text;
      case Token::Kind::flag: return t.text;
      case Token::Kind::end: return "the end of the file";
    }
    return "?";
  }

  double number(const std::string& what) {
    const Token t = next();
    if (t.kind != Token::Kind::number) fail(path_, t.line, "expected a number (" + what + "), found " + describe(t));
    last_line_ = t.line;
    return t.number;
  }
  int64_t count(const std::string& what) {
    const Token t = next();
    if (t.kind != Token::Kind::number || t.number < 0 || t.number != std::floor(t.number) || t.number > 1e9) {
      fail(path_, t.line, "expected a count (" + what + "), found " + describe(t));
    }
    return static_cast<int64_t>(t.number);
  }
  std::string string(const std::string& what) {
    const Token t = next();
    if (t.kind != Token::Kind::string) fail(path_, t.line, "expected a string (" + what + "), found " + describe(t));
    return t.text;
  }

  TextGridTier tier(int64_t index) {
    TextGridTier tier;
    const Token cls = next();
    const std::string where = "tier " + std::to_string(index);
    if (cls.kind != Token::Kind::string || (cls.text != "IntervalTier" && cls.text != "TextTier")) {
      fail(path_, cls.line,
           "expected the class of " + where + " (\"IntervalTier\" or \"TextTier\"), found " + describe(cls));
    }
    tier.kind = cls.text == "IntervalTier" ? TextGridTier::Kind::interval : TextGridTier::Kind::point;
    tier.name = string("the name of " + where);
    const std::string in = where + " '" + tier.name + "'";
    tier.xmin = number("xmin of " + in);
    tier.xmax = number("xmax of " + in);
    const int64_t n = count("the number of " +
                            std::string(tier.kind == TextGridTier::Kind::interval ? "intervals" : "points") + " of " +
                            in);
    for (int64_t k = 0; k < n; ++k) {
      const std::string item = std::to_string(k + 1) + " of " + in;
      if (tier.kind == TextGridTier::Kind::interval) {
        TextGridInterval iv;
        iv.xmin = number("xmin of interval " + item);
        iv.xmax = number("xmax of interval " + item);
        if (iv.xmax < iv.xmin) {
          fail(path_, last_line_,
               "interval " + item + " ends before it starts (xmin " + std::to_string(iv.xmin) + " > xmax " +
                   std::to_string(iv.xmax) + ")");
        }
        iv.text = string("text of interval " + item);
        tier.intervals.push_back(std::move(iv));
      } else {
        TextGridPoint p;
        p.time = number("time of point " + item);
        p.mark = string("mark of point " + item);
        tier.points.push_back(std::move(p));
      }
    }
    return tier;
  }

  Tokenizer tok_;
  const std::string& path_;
  int last_line_ = 1;
};

std::string fmt_number(double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  // Prefer the shortest form that reads back the same value ("0.5", not "0.50000000000000000").
  for (int prec = 1; prec <= 17; ++prec) {
    char s[64];
    std::snprintf(s, sizeof s, "%.*g", prec, v);
    if (std::strtod(s, nullptr) == v) return s;
  }
  return buf;
}

std::string quoted(const std::string& s) {
  std::string out = "\"";
  for (char c : s) {
    if (c == '"') out += '"';
    out += c;
  }
  return out + "\"";
}

}  // namespace

const TextGridTier* TextGrid::find_tier(const std::string& name) const {
  for (const auto& t : tiers) {
    if (t.name == name) return &t;
  }
  return nullptr;
}

TextGrid parse_textgrid(const std::string& bytes, const std::string& path) {
  if (bytes.compare(0, 12, "ooBinaryFile") == 0) {
    throw UserError(path + ": binary TextGrid files are not supported (save as a text file in Praat)");
  }
  const std::string text = to_utf8(bytes, path);
  return Parser(text, path).parse();
}

TextGrid read_textgrid(const std::string& path) { return parse_textgrid(fs::read_file(path), path); }

void write_textgrid(const std::string& path, const TextGrid& tg) {
  std::string o;
  o += "File type = \"ooTextFile\"\nObject class = \"TextGrid\"\n\n";
  o += "xmin = " + fmt_number(tg.xmin) + " \nxmax = " + fmt_number(tg.xmax) + " \n";
  o += "tiers? <exists> \nsize = " + std::to_string(tg.tiers.size()) + " \nitem []: \n";
  for (size_t t = 0; t < tg.tiers.size(); ++t) {
    const auto& tier = tg.tiers[t];
    const bool intervals = tier.kind == TextGridTier::Kind::interval;
    o += "    item [" + std::to_string(t + 1) + "]:\n";
    o += std::string("        class = \"") + (intervals ? "IntervalTier" : "TextTier") + "\" \n";
    o += "        name = " + quoted(tier.name) + " \n";
    o += "        xmin = " + fmt_number(tier.xmin) + " \n        xmax = " + fmt_number(tier.xmax) + " \n";
    if (intervals) {
      o += "        intervals: size = " + std::to_string(tier.intervals.size()) + " \n";
      for (size_t k = 0; k < tier.intervals.size(); ++k) {
        const auto& iv = tier.intervals[k];
        o += "        intervals [" + std::to_string(k + 1) + "]:\n";
        o += "            xmin = " + fmt_number(iv.xmin) + " \n            xmax = " + fmt_number(iv.xmax) + " \n";
        o += "            text = " + quoted(iv.text) + " \n";
      }
    } else {
      o += "        points: size = " + std::to_string(tier.points.size()) + " \n";
      for (size_t k = 0; k < tier.points.size(); ++k) {
        o += "        points [" + std::to_string(k + 1) + "]:\n";
        o += "            number = " + fmt_number(tier.points[k].time) + " \n";
        o += "            mark = " + quoted(tier.points[k].mark) + " \n";
      }
    }
  }
  fs::write_file_atomic(path, o);
}

std::vector<TextGridInterval> words(const TextGrid& tg) {
  const TextGridTier* chosen = nullptr;
  for (const auto& t : tg.tiers) {
    if (t.kind != TextGridTier::Kind::interval) continue;
    std::string lower = t.name;
    std::transform(lower.begin(), lower.end(), lower.begin(), [](unsigned char c) { return std::tolower(c); });
    if (lower.find("word") != std::string::npos) {
      chosen = &t;
      break;
    }
    if (!chosen) chosen = &t;  // the first interval tier, unless a later one is named like "words"
  }
  if (!chosen) {
    throw UserError((tg.path.empty() ? std::string("TextGrid") : tg.path) +
                    ": no interval tier to take words from (tiers: " + std::to_string(tg.tiers.size()) + ")");
  }
  std::vector<TextGridInterval> out;
  for (const auto& iv : chosen->intervals) {
    const bool blank = std::all_of(iv.text.begin(), iv.text.end(), [](unsigned char c) { return std::isspace(c); });
    if (!blank) out.push_back(iv);
  }
  return out;
}

}  // namespace ude2::io
