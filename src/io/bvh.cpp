#include "io/bvh.h"

#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <string_view>

#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"
#include "core/parallel.h"
#include "motion/fk.h"
#include "motion/rotations.h"

namespace ude2::io {

namespace {

constexpr double kPi = 3.14159265358979323846;

bool is_space(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\n' || c == '\f' || c == '\v'; }

// A BVH text cursor that knows its line number, for "PATH:LINE: ..." errors.
class Parser {
 public:
  Parser(const std::string& text, const std::string& path) : text_(text), path_(path) {}

  [[noreturn]] void fail(int64_t line, const std::string& what) const {
    throw UserError(path_ + ":" + std::to_string(line) + ": " + what);
  }
  [[noreturn]] void fail(const std::string& what) const { fail(line_, what); }

  // Bytes not read yet.
  size_t remaining() const { return pos_ < text_.size() ? text_.size() - pos_ : 0; }

  bool at_end() {
    skip_space();
    return pos_ >= text_.size();
  }
  int64_t line() const { return line_; }

  // Next whitespace-separated word ("" at the end of the text); its line is token_line().
  std::string_view token() {
    skip_space();
    token_line_ = line_;
    const size_t start = pos_;
    while (pos_ < text_.size() && !is_space(text_[pos_])) ++pos_;
    return std::string_view(text_).substr(start, pos_ - start);
  }
  int64_t token_line() const { return token_line_; }

  // The rest of the current line, trimmed (joint names may contain spaces).
  std::string rest_of_line() {
    while (pos_ < text_.size() && (text_[pos_] == ' ' || text_[pos_] == '\t')) ++pos_;
    const size_t start = pos_;
    while (pos_ < text_.size() && text_[pos_] != '\n') ++pos_;
    size_t end = pos_;
    while (end > start && is_space(text_[end - 1])) --end;
    return text_.substr(start, end - start);
  }

  void expect(std::string_view word, const std::string& context) {
    const auto t = token();
    if (t != word) fail(token_line_, found(t) + " " + context + ", expected " + quote(std::string(word)));
  }

  double number(const std::string& what) {
    const auto t = token();
    double v = 0;
    if (!parse_double(t, v)) fail(token_line_, what + " is " + found_word(t) + ", expected a number");
    return v;
  }

  // `word` and then a number, as one token or two ("Frames: 2" and "Frames:2", "Time:0.033"): assimp wants
  // them apart, Blender's reader splits words on white space too; taking both costs nothing.
  double keyword_number(std::string_view word, const std::string& context, const std::string& what) {
    const auto t = token();
    if (t == word) return number(what);
    double v = 0;
    if (t.size() > word.size() && t.substr(0, word.size()) == word) {
      if (!parse_double(t.substr(word.size()), v))
        fail(token_line_, what + " is " + quote(std::string(t.substr(word.size()))) + ", expected a number");
      return v;
    }
    fail(token_line_, found(t) + " " + context + ", expected " + quote(std::string(word)));
  }

  static std::string found(std::string_view t) {
    return t.empty() ? std::string("end of file") : "found " + quote(std::string(t));
  }
  static std::string found_word(std::string_view t) {
    return t.empty() ? std::string("missing (end of file)") : quote(std::string(t));
  }

  static bool parse_double(std::string_view t, double& v) {
    const char* b = t.data();
    const char* e = b + t.size();
    if (b != e && *b == '+') ++b;  // from_chars does not take a leading '+'
    if (b == e) return false;
    const auto r = std::from_chars(b, e, v);
    return r.ec == std::errc() && r.ptr == e;
  }

  // Frame rows: parse the values of the next non-blank line into `out`; false at the end of the text.
  // Sets `line_of_row`; counts values; a non-number throws.
  bool row(std::vector<double>& out, int64_t frame, int64_t& count, int64_t& line_of_row) {
    // Skip blank lines.
    while (true) {
      size_t p = pos_;
      while (p < text_.size() && (text_[p] == ' ' || text_[p] == '\t' || text_[p] == '\r')) ++p;
      if (p >= text_.size()) {
        pos_ = p;
        return false;
      }
      if (text_[p] == '\n') {
        pos_ = p + 1;
        ++line_;
        continue;
      }
      pos_ = p;
      break;
    }
    line_of_row = line_;
    count = 0;
    const char* s = text_.data();
    const size_t n = text_.size();
    while (true) {
      while (pos_ < n && (s[pos_] == ' ' || s[pos_] == '\t' || s[pos_] == '\r')) ++pos_;
      if (pos_ >= n) break;
      if (s[pos_] == '\n') {
        ++pos_;
        ++line_;
        break;
      }
      const char* b = s + pos_;
      const char* e = b;
      while (e < s + n && !is_space(*e)) ++e;
      const char* vb = (*b == '+') ? b + 1 : b;
      double v = 0;
      const auto r = std::from_chars(vb, e, v);
      if (r.ec != std::errc() || r.ptr != e || vb == e)
        fail(line_, "frame " + std::to_string(frame) + " value " + std::to_string(count + 1) + " " +
                        quote(std::string(b, e)) + " is not a number, expected numbers only");
      out.push_back(v);
      ++count;
      pos_ = static_cast<size_t>(e - s);
    }
    return true;
  }

  // Consume the remainder of the current line (after "Frame Time: t").
  void end_line() {
    while (pos_ < text_.size() && text_[pos_] != '\n') {
      if (!is_space(text_[pos_]))
        fail("unexpected " + quote(rest_of_line()) + " after Frame Time, expected a new line");
      ++pos_;
    }
    if (pos_ < text_.size()) {
      ++pos_;
      ++line_;
    }
  }

 private:
  void skip_space() {
    while (pos_ < text_.size() && is_space(text_[pos_])) {
      if (text_[pos_] == '\n') ++line_;
      ++pos_;
    }
  }

  const std::string& text_;
  const std::string& path_;
  size_t pos_ = 0;
  int64_t line_ = 1;
  int64_t token_line_ = 1;
};

bool channel_of(std::string_view name, BvhChannel& c) {
  static const std::pair<const char*, BvhChannel> table[] = {
      {"Xposition", BvhChannel::x_position}, {"Yposition", BvhChannel::y_position},
      {"Zposition", BvhChannel::z_position}, {"Xrotation", BvhChannel::x_rotation},
      {"Yrotation", BvhChannel::y_rotation}, {"Zrotation", BvhChannel::z_rotation}};
  for (const auto& [n, ch] : table) {
    if (name == n) {
      c = ch;
      return true;
    }
  }
  return false;
}

// The rest of a ROOT / JOINT / End Site line, and whether it ends with the block's opening brace: assimp reads
// "ROOT Hips {" as "ROOT Hips" and "{" (its words are split on white space alone).
std::string name_and_brace(Parser& p, bool& brace) {
  std::string rest = p.rest_of_line();
  brace = !rest.empty() && rest.back() == '{' && (rest.size() == 1 || is_space(rest[rest.size() - 2]));
  if (brace) {
    rest.pop_back();
    while (!rest.empty() && is_space(rest.back())) rest.pop_back();
  }
  return rest;
}

bool is_rotation(BvhChannel c) { return static_cast<int>(c) >= 3; }
int axis_of(BvhChannel c) { return static_cast<int>(c) % 3; }

// Frames per parallel task of the conversion (about 3 us a frame): a clip of a few hundred frames stays on one
// thread, where a thread team would cost more than it saves, and much more on a loaded machine.
constexpr int64_t kFramesPerTask = 512;

// Skeletons of real captures nest a dozen levels (a finger tip); the parser recurses per level, and 20,000 nested
// JOINTs overflowed the stack.
constexpr int kMaxJointDepth = 256;

// One "{ ... }" joint block; the opening brace is already consumed. `depth`: the joint's level (the root's is 0).
void parse_block(Parser& p, BvhData& data, int64_t self, int depth) {
  if (depth > kMaxJointDepth)
    p.fail(p.token_line(), "joint " + quote(data.joints[self].name) + " is nested deeper than " +
                               std::to_string(kMaxJointDepth) + " levels");
  bool have_offset = false;
  const auto name = [&] { return quote(data.joints[self].name); };
  while (true) {
    const auto t = p.token();
    const int64_t line = p.token_line();
    if (t.empty()) p.fail(line, "unexpected end of file inside joint " + name() + ", expected '}'");
    if (t == "}") break;
    if (t == "OFFSET") {
      for (int k = 0; k < 3; ++k) data.joints[self].offset[k] = p.number("OFFSET of joint " + name());
      have_offset = true;
    } else if (t == "CHANNELS") {
      if (data.joints[self].end_site) p.fail(line, "CHANNELS in End Site of " + name() + ", expected OFFSET only");
      const double n = p.number("CHANNELS count of joint " + name());
      if (n < 0 || n > 6 || n != std::floor(n))
        p.fail(line, "CHANNELS count " + std::to_string(n) + " of joint " + name() + ", expected 0 to 6");
      for (int k = 0; k < static_cast<int>(n); ++k) {
        const auto c = p.token();
        BvhChannel ch{};
        if (!channel_of(c, ch))
          p.fail(p.token_line(), "unknown channel " + Parser::found_word(c) + " in joint " + name() +
                                     ", expected one of Xposition Yposition Zposition Xrotation Yrotation Zrotation");
        auto& chans = data.joints[self].channels;
        if (std::find(chans.begin(), chans.end(), ch) != chans.end())
          p.fail(p.token_line(), "channel " + quote(std::string(c)) + " twice in joint " + name() +
                                     ", expected each channel at most once");
        chans.push_back(ch);
      }
    } else if (t == "JOINT" || t == "End") {
      if (data.joints[self].end_site) p.fail(line, quote(std::string(t)) + " inside an End Site, expected '}'");
      BvhJoint child;
      child.parent = self;
      bool brace = false;
      if (t == "JOINT") {
        child.name = name_and_brace(p, brace);
        if (child.name.empty()) p.fail(line, "JOINT without a name, expected 'JOINT name'");
      } else {
        p.expect("Site", "after 'End'");
        name_and_brace(p, brace);  // some exporters put a name after "End Site"
        child.name = data.joints[self].name + "_end";
        child.end_site = true;
      }
      data.joints.push_back(std::move(child));
      const auto child_index = static_cast<int64_t>(data.joints.size()) - 1;
      if (!brace)
        p.expect("{", "after " + std::string(t == "JOINT" ? "JOINT " : "End Site of ") +
                          quote(data.joints[t == "JOINT" ? child_index : self].name));
      parse_block(p, data, child_index, depth + 1);
    } else {
      p.fail(line, "unexpected " + quote(std::string(t)) + " in joint " + name() +
                       ", expected OFFSET, CHANNELS, JOINT, End Site or '}'");
    }
  }
  if (!have_offset) p.fail(p.token_line(), "joint " + name() + " has no OFFSET, expected 'OFFSET x y z'");
}

}  // namespace

const char* channel_name(BvhChannel c) {
  static const char* names[] = {"Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"};
  return names[static_cast<int>(c)];
}

int64_t BvhData::num_channels() const {
  int64_t n = 0;
  for (const auto& j : joints) n += static_cast<int64_t>(j.channels.size());
  return n;
}

std::vector<int64_t> BvhData::channel_starts() const {
  std::vector<int64_t> starts(joints.size());
  int64_t n = 0;
  for (size_t j = 0; j < joints.size(); ++j) {
    starts[j] = n;
    n += static_cast<int64_t>(joints[j].channels.size());
  }
  return starts;
}

std::string rotation_order(const BvhJoint& joint) {
  std::string order;
  for (auto c : joint.channels) {
    if (is_rotation(c)) order.push_back("XYZ"[axis_of(c)]);
  }
  if (order.empty()) return order;
  for (char a : std::string("XYZ")) {
    if (order.find(a) == std::string::npos) order.push_back(a);
  }
  return order;
}

BvhData parse_bvh(const std::string& file_text, const std::string& path) {
  // Classic Mac line ends (a lone CR) are line ends to assimp (any white space) and Blender (it splits on CR when
  // the file has no LF): read them as LF, so that frames stay one per line and errors name the right line.
  std::string lf_text;
  const size_t cr = file_text.find('\r');
  const bool lone_cr = cr != std::string::npos && file_text.find("\r\n") == std::string::npos;
  if (lone_cr) {
    lf_text = file_text;
    std::replace(lf_text.begin(), lf_text.end(), '\r', '\n');
  }
  const std::string& text = lone_cr ? lf_text : file_text;
  Parser p(text, path);
  BvhData data;
  p.expect("HIERARCHY", "at the start of the file");
  p.expect("ROOT", "after HIERARCHY");
  BvhJoint root;
  bool brace = false;
  root.name = name_and_brace(p, brace);
  if (root.name.empty()) p.fail("ROOT without a name, expected 'ROOT name'");
  data.joints.push_back(root);
  if (!brace) p.expect("{", "after ROOT " + quote(root.name));
  parse_block(p, data, 0, 0);

  auto t = p.token();
  if (t == "ROOT") p.fail(p.token_line(), "a second ROOT, expected one skeleton per file and then MOTION");
  if (t != "MOTION")
    p.fail(p.token_line(), (t.empty() ? std::string("truncated file: end of file") : Parser::found(t)) +
                               " after the hierarchy, expected 'MOTION'");
  const double frames = p.keyword_number("Frames:", "in the MOTION header", "Frames");
  const int64_t frames_line = p.token_line();
  if (!(frames >= 0) || frames != std::floor(frames) || frames > 1e15)
    p.fail(frames_line, "Frames: " + fmt::format("{:g}", frames) + ", expected a whole number from 0 to 1e15");
  p.expect("Frame", "after Frames");
  data.frame_time = p.keyword_number("Time:", "after 'Frame'", "Frame Time");
  if (!(data.frame_time > 0) || !std::isfinite(data.frame_time))
    p.fail(p.token_line(), "Frame Time " + std::to_string(data.frame_time) + ", expected seconds > 0");
  p.end_line();

  if (frames == 0) p.fail(frames_line, "Frames: 0, expected at least one frame of motion");
  const int64_t channels = data.num_channels();
  // Every frame needs at least two bytes per channel ("0 "): a count the rest of the file cannot hold is refused
  // before anything is reserved for it (Frames: 1e12 was a bad_alloc).
  const double most = std::floor(static_cast<double>(p.remaining()) / (2.0 * std::max<int64_t>(1, channels))) + 1;
  if (frames > most)
    p.fail(frames_line, fmt::format("Frames: {:g}, but the remaining {} bytes hold at most {:g} frames of {} channels",
                                    frames, p.remaining(), most, channels));
  data.num_frames = static_cast<int64_t>(frames);
  data.frames.reserve(static_cast<size_t>(data.num_frames * channels));
  for (int64_t k = 1; k <= data.num_frames; ++k) {
    int64_t count = 0, line = 0;
    if (!p.row(data.frames, k, count, line))
      p.fail("truncated file: " + std::to_string(k - 1) + " frames, expected " + std::to_string(data.num_frames) +
             " (Frames:)");
    if (count != channels)
      p.fail(line, "frame " + std::to_string(k) + " has " + std::to_string(count) + " values, expected " +
                       std::to_string(channels));
  }
  // Frame lines past the declared count: assimp and Blender read the declared frames and ignore the rest (Debian's
  // assimp-testmodels Boxing_Toes.bvh has one more), so do we, with a warning that says what was ignored. Anything
  // else after the frames is still an error.
  std::vector<double> ignored;
  int64_t extra = 0, first_extra = 0;
  for (int64_t k = data.num_frames + 1; !p.at_end(); ++k) {
    int64_t count = 0, line = 0;
    ignored.clear();
    if (!p.row(ignored, k, count, line)) break;
    if (count != channels)
      p.fail(line, "a line of " + std::to_string(count) + " values after the " + std::to_string(data.num_frames) +
                       " frames declared by Frames:, expected frames of " + std::to_string(channels) +
                       " values or the end of file");
    if (extra++ == 0) first_extra = line;
  }
  if (extra > 0)
    log::warn("bvh",
              "{}: {} frame line(s) after the {} declared by Frames: (from line {}) ignored, as assimp and "
              "Blender do",
              path, extra, data.num_frames, first_extra);
  return data;
}

BvhData read_bvh_data(const std::string& path) { return parse_bvh(fs::read_file(path), path); }

namespace {

void append_number(std::string& out, double v, int precision) {
  char buf[64];
  auto r = std::to_chars(buf, buf + sizeof(buf), v, std::chars_format::fixed, precision);
  if (r.ec != std::errc()) r = std::to_chars(buf, buf + sizeof(buf), v);  // huge values
  out.append(buf, r.ptr);
}

void format_joint(const BvhData& data, const std::vector<std::vector<int64_t>>& children, int64_t j, int depth,
                  int precision, std::string& out) {
  const auto& joint = data.joints[j];
  const std::string indent(depth, '\t');
  if (joint.end_site) out += indent + "End Site\n";
  else out += indent + (joint.parent < 0 ? "ROOT " : "JOINT ") + joint.name + "\n";
  out += indent + "{\n" + indent + "\tOFFSET";
  for (double v : joint.offset) {
    out += ' ';
    append_number(out, v, precision);
  }
  out += '\n';
  if (!joint.end_site) {
    out += indent + "\tCHANNELS " + std::to_string(joint.channels.size());
    for (auto c : joint.channels) out += std::string(" ") + channel_name(c);
    out += '\n';
  }
  for (auto c : children[j]) format_joint(data, children, c, depth + 1, precision, out);
  out += indent + "}\n";
}

}  // namespace

std::string format_bvh_hierarchy(const BvhData& data, int precision) {
  if (data.joints.empty()) throw UserError("format_bvh: no joints, expected a skeleton");
  std::vector<std::vector<int64_t>> children(data.joints.size());
  for (size_t j = 1; j < data.joints.size(); ++j) children[data.joints[j].parent].push_back(j);
  std::string out = "HIERARCHY\n";
  format_joint(data, children, 0, 0, precision, out);
  return out + "MOTION\n";
}

std::string format_bvh_frame_time(const BvhData& data) {
  char ft[64];
  auto r = std::to_chars(ft, ft + sizeof(ft), data.frame_time, std::chars_format::general, 10);
  return "Frame Time: " + std::string(ft, r.ptr) + "\n";
}

std::string format_bvh_frames(const BvhData& data, int precision) {
  std::string out;
  const int64_t c = data.num_channels();
  out.reserve(data.frames.size() * (precision + 6));
  for (int64_t t = 0; t < data.num_frames; ++t) {
    for (int64_t k = 0; k < c; ++k) {
      if (k) out += ' ';
      append_number(out, data.frames[t * c + k], precision);
    }
    out += '\n';
  }
  return out;
}

std::string format_bvh(const BvhData& data, int precision) {
  return format_bvh_hierarchy(data, precision) + "Frames: " + std::to_string(data.num_frames) + "\n" +
         format_bvh_frame_time(data) + format_bvh_frames(data, precision);
}

BvhStreamWriter::BvhStreamWriter(std::string path, BvhWriteOptions options)
    : path_(std::move(path)), options_(std::move(options)) {}

BvhStreamWriter::~BvhStreamWriter() {
  if (file_) {
    std::fclose(file_);
    std::remove(aside_.c_str());
  }
}

void BvhStreamWriter::put(const std::string& s) {
  std::FILE* f = file_ ? file_ : stdout;
  if (std::fwrite(s.data(), 1, s.size(), f) != s.size() || std::fflush(f) != 0)
    throw UserError((file_ ? aside_ : std::string("stdout")) + ": " + fs::errno_message(errno));
}

void BvhStreamWriter::write(const MotionClip& chunk) {
  const BvhData data = clip_to_bvh(chunk, options_);
  if (!started_) {
    hierarchy_ = format_bvh_hierarchy(data, options_.precision);
    frame_time_ = format_bvh_frame_time(data);
    if (path_ == "-") {
      put(hierarchy_ + frame_time_);  // a stream has no frame count
    } else {
      if (!fs::parent_dir(path_).empty()) fs::make_directories(fs::parent_dir(path_));
      aside_ = path_ + ".frames-" + std::to_string(::getpid());
      file_ = std::fopen(aside_.c_str(), "w+b");
      if (!file_) throw UserError(aside_ + ": " + fs::errno_message(errno));
    }
    started_ = true;
  }
  put(format_bvh_frames(data, options_.precision));
  frames_ += data.num_frames;
}

void BvhStreamWriter::close() {
  if (!file_) return;
  fs::AtomicWriter out(path_);
  const std::string head = hierarchy_ + "Frames: " + std::to_string(frames_) + "\n" + frame_time_;
  out.write(head.data(), head.size());
  if (std::fseek(file_, 0, SEEK_SET) != 0) throw UserError(aside_ + ": " + fs::errno_message(errno));
  std::vector<char> buffer(1 << 16);
  size_t n = 0;
  while ((n = std::fread(buffer.data(), 1, buffer.size(), file_)) > 0) out.write(buffer.data(), n);
  if (std::ferror(file_)) throw UserError(aside_ + ": " + fs::errno_message(errno));
  out.commit();
  std::fclose(file_);
  file_ = nullptr;
  std::remove(aside_.c_str());
}

void write_bvh_data(const std::string& path, const BvhData& data, int precision) {
  fs::write_file_atomic(path, format_bvh(data, precision));
}

double guess_metres_per_unit(double height) {
  if (!(height > 0) || !std::isfinite(height)) return 1.0;
  const double units[] = {1.0, 0.01, 0.001, 0.0254, 0.0254 / 0.45};
  double best = 1.0, best_err = 1e300;
  for (double u : units) {
    const double err = std::abs(std::log(height * u / 1.7));
    if (err < best_err) {
      best_err = err;
      best = u;
    }
  }
  return best;
}

MotionClip bvh_to_clip(const BvhData& data, const std::string& name, const BvhReadOptions& options) {
  if (data.joints.empty()) throw UserError("bvh " + quote(name) + ": no joints, expected a skeleton");
  const auto all_starts = data.channel_starts();
  const int64_t channels = data.num_channels();
  const int64_t t = data.num_frames;
  if (static_cast<int64_t>(data.frames.size()) != t * channels)
    throw UserError("bvh " + quote(name) + ": " + std::to_string(data.frames.size()) + " frame values, expected " +
                    std::to_string(t * channels));

  // The joints the clip keeps (End Sites are leaves without channels, so dropping them changes no column).
  std::vector<int64_t> keep, new_index(data.joints.size(), -1);
  for (size_t j = 0; j < data.joints.size(); ++j) {
    if (data.joints[j].end_site && !options.keep_end_sites) continue;
    new_index[j] = static_cast<int64_t>(keep.size());
    keep.push_back(j);
  }
  const auto nj = static_cast<int64_t>(keep.size());

  Skeleton skel;
  skel.name = name;
  std::vector<double> offsets_flat;
  bool any_end = false;
  for (auto j : keep) {
    const auto& bj = data.joints[j];
    skel.joints.push_back(bj.name);
    skel.parents.push_back(bj.parent < 0 ? -1 : new_index[bj.parent]);
    skel.end_sites.push_back(bj.end_site);
    any_end = any_end || bj.end_site;
    offsets_flat.insert(offsets_flat.end(), bj.offset.begin(), bj.offset.end());
  }
  if (!any_end) skel.end_sites.clear();
  auto offsets64 = torch::tensor(offsets_flat, torch::kDouble).view({nj, 3});
  skel.offsets = offsets64.to(torch::kFloat32);

  // The frame column of each joint's three angles (in its rotation order) and of each position axis; -1 for an
  // absent channel, which reads as 0.
  struct JointColumns {
    std::array<int, 3> axes{0, 1, 2};  // the rotation order's axes; XYZ for a joint without rotation channels
    std::array<int64_t, 3> rot{-1, -1, -1}, pos{-1, -1, -1};
  };
  std::vector<JointColumns> columns(nj);
  bool non_root_positions = false;
  for (int64_t k = 0; k < nj; ++k) {
    const auto& bj = data.joints[keep[k]];
    std::string order = rotation_order(bj);
    if (order.empty()) order = "XYZ";  // no rotation channels: all three angles read 0
    auto& jc = columns[k];
    jc.axes = euler_axes(order);
    for (size_t c = 0; c < bj.channels.size(); ++c) {
      const auto ch = bj.channels[c];
      const int64_t col = all_starts[keep[k]] + static_cast<int64_t>(c);
      if (is_rotation(ch)) jc.rot[order.find("XYZ"[axis_of(ch)])] = col;
      else jc.pos[axis_of(ch)] = col;
    }
    for (int a = 0; a < 3; ++a)
      if (k > 0 && jc.pos[a] >= 0) non_root_positions = true;
  }

  // Frame by frame as plain loops (a few tensor ops per joint and frame cost ten times the parse): local rotation
  // matrices from the angles (radians), their axis-angle, the root translation and, with non-root position
  // channels, per-frame local offsets (for the root and every other joint a position channel replaces the OFFSET
  // component it names). All in double, as the tensor form of the same formulas was.
  auto rotmats = torch::empty({t, nj, 3, 3}, torch::kDouble);
  auto axis_angles = torch::empty({t, nj, 3}, torch::kDouble);
  auto root_translation = torch::empty({t, 3}, torch::kDouble);
  torch::Tensor local_offsets;  // [T, J, 3] or undefined
  if (non_root_positions) local_offsets = torch::empty({t, nj, 3}, torch::kDouble);
  {
    const double* frames = data.frames.data();
    const double* off = offsets_flat.data();
    double* rm = rotmats.data_ptr<double>();
    double* aa = axis_angles.data_ptr<double>();
    double* root = root_translation.data_ptr<double>();
    double* lo = non_root_positions ? local_offsets.data_ptr<double>() : nullptr;
    parallel::chunks(t, kFramesPerTask, [&](int64_t begin, int64_t end) {
      for (int64_t f = begin; f < end; ++f) {
        const double* row = frames + f * channels;
        const auto value = [row](int64_t col) { return col < 0 ? 0.0 : row[col]; };
        for (int64_t k = 0; k < nj; ++k) {
          const auto& jc = columns[k];
          const double angles[3] = {value(jc.rot[0]) * (kPi / 180.0), value(jc.rot[1]) * (kPi / 180.0),
                                    value(jc.rot[2]) * (kPi / 180.0)};
          double* m = rm + (f * nj + k) * 9;
          rot3::euler_to_matrix(angles, jc.axes, m);
          rot3::matrix_to_axis_angle(m, aa + (f * nj + k) * 3);
          if (lo) {
            for (int a = 0; a < 3; ++a)
              lo[(f * nj + k) * 3 + a] = k > 0 && jc.pos[a] >= 0 ? row[jc.pos[a]] : off[k * 3 + a];
          }
        }
        for (int a = 0; a < 3; ++a) root[f * 3 + a] = columns[0].pos[a] >= 0 ? row[columns[0].pos[a]] : off[a];
      }
    });
  }

  // Body size for the unit guess and the tolerance: FK of up to 16 evenly spaced frames (rest pose without frames).
  torch::Tensor sample_r, sample_root, sample_off;
  if (t > 0) {
    auto idx = torch::linspace(0, static_cast<double>(t - 1), std::min<int64_t>(t, 16), torch::kDouble)
                   .round()
                   .to(torch::kLong);
    sample_r = rotmats.index_select(0, idx);
    sample_root = root_translation.index_select(0, idx);
    if (local_offsets.defined()) sample_off = local_offsets.index_select(0, idx);
  } else {
    sample_r = torch::eye(3, torch::kDouble).expand({1, nj, 3, 3});
    sample_root = offsets64[0].unsqueeze(0);
  }
  Skeleton skel64 = skel;
  skel64.offsets = offsets64;
  skel.validate();
  auto sample_pos = forward_kinematics(skel64, sample_r, sample_root, sample_off).positions;  // [S, J, 3]
  // The root is left out of the body size: some files (Bandai-Namco) keep a static root on the floor at the origin
  // while the hips walk away from it, which would make the "body" as large as the walk.
  if (nj > 2) sample_pos = sample_pos.narrow(1, 1, nj - 1);
  const double height = (std::get<0>(sample_pos.max(1)) - std::get<0>(sample_pos.min(1))).max().item<double>();
  skel.metres_per_unit = options.metres_per_unit > 0 ? options.metres_per_unit : guess_metres_per_unit(height);

  if (local_offsets.defined()) {
    double moved = 0;
    bool nan = false;  // a "nan" in the file keeps the offsets, as a NaN maximum did
    const double* lo = local_offsets.data_ptr<double>();
    for (int64_t i = 0; i < t * nj * 3; ++i) {
      const double d = std::abs(lo[i] - offsets_flat[i % (nj * 3)]);
      nan = nan || std::isnan(d);
      moved = std::max(moved, d);
    }
    if (!nan && moved <= options.offset_tolerance * height) local_offsets = torch::Tensor();
  }

  MotionClip clip;
  clip.skeleton = std::move(skel);
  double fps = 1.0 / data.frame_time;
  if (std::abs(fps - std::round(fps)) <= 1e-4 * fps) fps = std::round(fps);
  clip.fps = fps;
  clip.root_translation = root_translation.to(torch::kFloat32);
  clip.rotations = axis_angles.to(torch::kFloat32);
  if (local_offsets.defined()) clip.joint_offsets = local_offsets.to(torch::kFloat32);
  return clip;
}

MotionClip read_bvh(const std::string& path, const BvhReadOptions& options) {
  auto data = read_bvh_data(path);
  auto stem = path.substr(path.find_last_of('/') == std::string::npos ? 0 : path.find_last_of('/') + 1);
  const auto dot = stem.find_last_of('.');
  if (dot != std::string::npos && dot > 0) stem = stem.substr(0, dot);
  try {
    return bvh_to_clip(data, stem, options);
  } catch (const UserError& e) {
    throw UserError(path + ": " + e.what());
  }
}

BvhData clip_to_bvh(const MotionClip& clip, const BvhWriteOptions& options) {
  clip.validate("clip_to_bvh");
  return validated_clip_to_bvh(clip, options);
}

BvhData validated_clip_to_bvh(const MotionClip& clip, const BvhWriteOptions& options) {
  const auto& skel = clip.skeleton;
  const int64_t nj = skel.num_joints();
  const int64_t t = clip.num_frames();
  std::string order = options.rotation_order;
  {
    // Validates the order (UserError naming it).
    euler_to_matrix(torch::zeros({3}, torch::kDouble), order);
    for (auto& ch : order) ch = static_cast<char>(std::toupper(ch));
  }
  const auto children = skel.children();
  for (int64_t j = 0; j < nj; ++j) {
    if (skel.is_end_site(j) && !children[j].empty())
      throw UserError("clip_to_bvh: End Site joint " + quote(skel.joints[j]) + " has children, expected a leaf");
    if (j == 0 && skel.is_end_site(0)) throw UserError("clip_to_bvh: the root cannot be an End Site");
  }
  auto offsets64 = skel.offsets.to(torch::kDouble).contiguous();

  // Joints whose per-frame offsets differ from the rest offset get position channels.
  std::vector<bool> moving(nj, false);
  if (clip.joint_offsets.defined() && t > 0) {
    auto jo = clip.joint_offsets.to(torch::kDouble);
    const double scale = std::max(1e-12, offsets64.abs().max().item<double>());
    auto diff = std::get<0>((jo - offsets64).abs().view({t, nj * 3}).max(0)).view({nj, 3}).amax(1).contiguous();
    const double* d = diff.data_ptr<double>();
    for (int64_t j = 1; j < nj; ++j) moving[j] = d[j] > 1e-6 * scale;
  }

  // Depth-first order: BVH nests children in their parent's block, so rows follow this order.
  std::vector<int64_t> dfs, stack{0};
  while (!stack.empty()) {
    const auto j = stack.back();
    stack.pop_back();
    dfs.push_back(j);
    for (auto it = children[j].rbegin(); it != children[j].rend(); ++it) stack.push_back(*it);
  }
  std::vector<int64_t> slot(nj);
  for (size_t k = 0; k < dfs.size(); ++k) slot[dfs[k]] = static_cast<int64_t>(k);

  BvhData data;
  data.frame_time = 1.0 / clip.fps;
  data.num_frames = t;
  std::vector<BvhChannel> rot_channels;
  for (char a : order) rot_channels.push_back(static_cast<BvhChannel>(3 + (a - 'X')));
  const std::vector<BvhChannel> pos_channels{BvhChannel::x_position, BvhChannel::y_position, BvhChannel::z_position};
  // Column sources in src = [positions (J*3) | angles (J*3)].
  std::vector<int64_t> cols;
  const double* off = offsets64.data_ptr<double>();
  for (auto j : dfs) {
    BvhJoint bj;
    bj.name = skel.joints[j];
    bj.parent = skel.parents[j] < 0 ? -1 : slot[skel.parents[j]];
    bj.offset = {off[j * 3], off[j * 3 + 1], off[j * 3 + 2]};
    bj.end_site = skel.is_end_site(j);
    if (!bj.end_site) {
      if (j == 0 || moving[j]) {
        bj.channels = pos_channels;
        for (int a = 0; a < 3; ++a) cols.push_back(j * 3 + a);
      }
      bj.channels.insert(bj.channels.end(), rot_channels.begin(), rot_channels.end());
      for (int a = 0; a < 3; ++a) cols.push_back(nj * 3 + j * 3 + a);
    }
    data.joints.push_back(std::move(bj));
  }

  if (t > 0) {
    auto euler = matrix_to_euler(axis_angle_to_matrix(clip.rotations.to(torch::kDouble)), order) * (180.0 / kPi);
    auto positions = clip.joint_offsets.defined() ? clip.joint_offsets.to(torch::kDouble).clone()
                                                  : offsets64.expand({t, nj, 3}).clone();
    positions.select(1, 0).copy_(clip.root_translation.to(torch::kDouble));
    auto src = torch::cat({positions.reshape({t, nj * 3}), euler.reshape({t, nj * 3})}, 1);
    auto rows = src.index_select(1, torch::tensor(cols, torch::kLong)).contiguous();
    data.frames.assign(rows.data_ptr<double>(), rows.data_ptr<double>() + rows.numel());
  }
  return data;
}

void write_bvh(const std::string& path, const MotionClip& clip, const BvhWriteOptions& options) {
  clip.validate(path);
  write_bvh_data(path, validated_clip_to_bvh(clip, options), options.precision);
}

}  // namespace ude2::io
