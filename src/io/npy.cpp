#include "io/npy.h"

#include <unistd.h>
#include <zip.h>

#include <algorithm>
#include <cctype>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <functional>
#include <memory>
#include <torch/torch.h>

#include "core/error.h"
#include "core/fs.h"
#include "io/utf8.h"

namespace ude2::io {

namespace {

const char kMagic[] = "\x93NUMPY";
constexpr size_t kMagicSize = 6;

bool host_is_little_endian() {
  const uint16_t one = 1;
  unsigned char first = 0;
  std::memcpy(&first, &one, 1);
  return first == 1;
}

[[noreturn]] void fail(const std::string& where, const std::string& what) { throw UserError(where + ": " + what); }

std::string shape_string(const std::vector<int64_t>& shape) {
  std::string s = "(";
  for (size_t i = 0; i < shape.size(); ++i) {
    s += std::to_string(shape[i]);
    if (shape.size() == 1 || i + 1 < shape.size()) s += shape.size() == 1 ? "," : ", ";
  }
  return s + ")";
}

// Number of elements, refusing negative extents and products that overflow (a corrupt header).
int64_t element_count(const std::vector<int64_t>& shape, const std::string& where) {
  // The product of the non-zero dimensions must fit too, even when a zero makes the count 0: the tensor's
  // strides are products of them (a shape (9, 0, 8e15, 2000) overflowed its strides and crashed in LibTorch;
  // found by fuzz-npy).
  int64_t n = 1;
  bool empty = false;
  for (int64_t d : shape) {
    if (d < 0) fail(where, "negative dimension in shape " + shape_string(shape));
    if (d == 0) {
      empty = true;
      continue;
    }
    if (n > INT64_MAX / d) fail(where, "shape " + shape_string(shape) + " is too large");
    n *= d;
  }
  return empty ? 0 : n;
}

void check_data_size(size_t size, int64_t count, int64_t item_size, const std::vector<int64_t>& shape,
                     const std::string& where) {
  if (count > 0 && item_size > INT64_MAX / count) fail(where, "shape " + shape_string(shape) + " is too large");
  const auto expected = static_cast<uint64_t>(count * item_size);
  if (size < expected) {
    fail(where, "truncated array data: shape " + shape_string(shape) + " needs " + std::to_string(expected) +
                    " bytes, found " + std::to_string(size));
  }
  if (size > expected) {
    fail(where, "array data has " + std::to_string(size - expected) + " bytes more than shape " + shape_string(shape) +
                    " needs (" + std::to_string(expected) + "): corrupt file?");
  }
}

bool needs_swap(const NpyDtype& dtype) {
  if (dtype.item_size <= 1 || dtype.kind == 'S') return false;
  if (dtype.byte_order == '<') return !host_is_little_endian();
  if (dtype.byte_order == '>') return host_is_little_endian();
  return false;  // '|' or '=': native
}

// Swap each `unit`-byte word of `buf` in place.
void swap_units(std::string& buf, int64_t unit) {
  for (size_t i = 0; i + unit <= buf.size(); i += unit) std::reverse(buf.begin() + i, buf.begin() + i + unit);
}

// Reverse the axis order of a C-order tensor that holds Fortran-order data, then make it C order.
torch::Tensor from_fortran(const torch::Tensor& t) {
  std::vector<int64_t> perm(t.dim());
  for (int64_t i = 0; i < t.dim(); ++i) perm[i] = t.dim() - 1 - i;
  return t.permute(perm).contiguous();
}

std::vector<int64_t> reversed(std::vector<int64_t> v) {
  std::reverse(v.begin(), v.end());
  return v;
}

// ---- the header: a Python dict literal such as {'descr': '<f4', 'fortran_order': False, 'shape': (3, 4), }

struct Header {
  std::string descr;
  bool fortran_order = false;
  std::vector<int64_t> shape;
};

class HeaderParser {
 public:
  HeaderParser(const std::string& text, const std::string& where) : s_(text), where_(where) {}

  Header parse() {
    Header h;
    bool have_descr = false, have_order = false, have_shape = false;
    expect('{');
    while (true) {
      skip_space();
      if (peek() == '}') break;
      const std::string key = parse_string();
      expect(':');
      skip_space();
      if (key == "descr") {
        if (peek() == '[') bad("structured dtypes (a list of fields in 'descr') are not supported");
        h.descr = parse_string();
        have_descr = true;
      } else if (key == "fortran_order") {
        h.fortran_order = parse_bool();
        have_order = true;
      } else if (key == "shape") {
        h.shape = parse_shape();
        have_shape = true;
      } else {
        bad("unexpected key '" + key + "' (expected descr, fortran_order, shape)");
      }
      skip_space();
      if (peek() == ',') {
        ++pos_;
        continue;
      }
      skip_space();
      if (peek() != '}') bad("expected ',' or '}'");
    }
    if (!have_descr || !have_order || !have_shape) bad("header lacks one of 'descr', 'fortran_order', 'shape'");
    return h;
  }

 private:
  [[noreturn]] void bad(const std::string& what) const {
    fail(where_, "bad .npy header at character " + std::to_string(pos_) + ": " + what + " (header: " + s_ + ")");
  }
  void skip_space() {
    while (pos_ < s_.size() && std::isspace(static_cast<unsigned char>(s_[pos_]))) ++pos_;
  }
  char peek() const { return pos_ < s_.size() ? s_[pos_] : '\0'; }
  void expect(char c) {
    skip_space();
    if (peek() != c) bad(std::string("expected '") + c + "'");
    ++pos_;
  }
  std::string parse_string() {
    skip_space();
    const char q = peek();
    if (q != '\'' && q != '"') bad("expected a quoted string");
    const size_t end = s_.find(q, pos_ + 1);
    if (end == std::string::npos) bad("unterminated string");
    std::string v = s_.substr(pos_ + 1, end - pos_ - 1);
    pos_ = end + 1;
    return v;
  }
  bool parse_bool() {
    if (s_.compare(pos_, 4, "True") == 0) {
      pos_ += 4;
      return true;
    }
    if (s_.compare(pos_, 5, "False") == 0) {
      pos_ += 5;
      return false;
    }
    bad("expected True or False");
  }
  std::vector<int64_t> parse_shape() {
    std::vector<int64_t> shape;
    expect('(');
    while (true) {
      skip_space();
      if (peek() == ')') break;
      if (!std::isdigit(static_cast<unsigned char>(peek()))) bad("expected a dimension");
      int64_t v = 0;
      while (std::isdigit(static_cast<unsigned char>(peek()))) {
        if (v > (INT64_MAX - 9) / 10) bad("dimension too large");
        v = v * 10 + (s_[pos_++] - '0');
      }
      if (peek() == 'L') ++pos_;  // Python 2 long literal ("3L")
      shape.push_back(v);
      skip_space();
      if (peek() == ',') ++pos_;
      else if (peek() != ')') bad("expected ',' or ')' in shape");
    }
    ++pos_;
    return shape;
  }

  const std::string& s_;
  const std::string& where_;
  size_t pos_ = 0;
};

std::string build_header(const std::string& descr, const std::vector<int64_t>& shape) {
  std::string dict = "{'descr': '" + descr + "', 'fortran_order': False, 'shape': " + shape_string(shape) + ", }";
  // numpy pads so that the data starts on a 64-byte boundary; the header ends with '\n'.
  const bool v2 = dict.size() + 1 + kMagicSize + 4 > 65535;
  const size_t prefix = kMagicSize + 2 + (v2 ? 4 : 2);
  const size_t total = (prefix + dict.size() + 1 + 63) / 64 * 64;
  dict.append(total - prefix - dict.size() - 1, ' ');
  dict += '\n';
  std::string out(kMagic, kMagicSize);
  out += static_cast<char>(v2 ? 2 : 1);
  out += static_cast<char>(0);
  const auto n = static_cast<uint32_t>(dict.size());
  for (int i = 0; i < (v2 ? 4 : 2); ++i) out += static_cast<char>((n >> (8 * i)) & 0xFF);
  return out + dict;
}

// ---- zip helpers

struct ZipCloser {
  void operator()(zip_t* z) const {
    if (z) zip_discard(z);
  }
};
using ZipPtr = std::unique_ptr<zip_t, ZipCloser>;

std::string zip_open_error(int code) {
  zip_error_t err;
  zip_error_init_with_code(&err, code);
  std::string msg = zip_error_strerror(&err);
  zip_error_fini(&err);
  return msg;
}

std::string strip_npy_suffix(const std::string& name) {
  if (name.size() > 4 && name.compare(name.size() - 4, 4, ".npy") == 0) return name.substr(0, name.size() - 4);
  return name;
}

template <typename Map>
std::string key_list(const Map& m) {
  std::string s;
  for (const auto& kv : m) s += (s.empty() ? "" : ", ") + kv.first;
  return s.empty() ? "(none)" : s;
}

}  // namespace

NpyDtype parse_npy_dtype(const std::string& descr, const std::string& where) {
  NpyDtype d;
  size_t i = 0;
  char order = '=';
  if (!descr.empty() && std::strchr("<>|=", descr[0])) order = descr[i++];
  if (i >= descr.size()) fail(where, "bad dtype '" + descr + "'");
  d.kind = descr[i++];
  const std::string digits = descr.substr(i);
  if (digits.empty() || digits.size() > 9 ||
      !std::all_of(digits.begin(), digits.end(), [](char c) { return std::isdigit(static_cast<unsigned char>(c)); })) {
    if (d.kind == 'O')
      fail(where, "object arrays (dtype '" + descr +
                      "') are pickled Python objects and are not "
                      "read; save the array with a numeric or string dtype");
    fail(where, "bad dtype '" + descr + "' (expected e.g. '<f4', '<i8', '|b1', '<U6')");
  }
  const int64_t n = std::stoll(digits);
  switch (d.kind) {
    case 'b':
      if (n != 1) fail(where, "bad bool dtype '" + descr + "'");
      d.item_size = 1;
      break;
    case 'i':
    case 'u':
      if (n != 1 && n != 2 && n != 4 && n != 8) fail(where, "unsupported integer dtype '" + descr + "'");
      d.item_size = n;
      break;
    case 'f':
      if (n != 2 && n != 4 && n != 8) {
        fail(where, "unsupported float dtype '" + descr + "' (float16/32/64 are read; long double is not)");
      }
      d.item_size = n;
      break;
    case 'U':
    case 'S':
      // A zero-width string holds nothing, and its items take no bytes of the file: 128 bytes of '|S0' with
      // shape (1e8,) became 3.3 GB of empty strings.
      if (n == 0)
        fail(where, "dtype '" + descr + "' has zero bytes per item; expected strings of at least one character");
      d.item_size = d.kind == 'U' ? 4 * n : n;
      break;
    case 'O':
      fail(where, "object arrays (dtype '" + descr +
                      "') are pickled Python objects and are not read; save the "
                      "array with a numeric or string dtype");
    case 'c': fail(where, "complex dtype '" + descr + "' is not supported");
    default:
      fail(where, "unsupported dtype '" + descr + "' (expected bool, int, uint, float or unicode/bytes strings)");
  }
  if (order == '=') order = d.item_size > 1 && d.kind != 'S' ? (host_is_little_endian() ? '<' : '>') : '|';
  if (order == '|' && d.item_size > 1 && d.kind != 'S') {
    fail(where, "dtype '" + descr + "' has several bytes per item but no byte order ('<' or '>')");
  }
  d.byte_order = order;
  return d;
}

torch::ScalarType npy_torch_type(const NpyDtype& d, const std::string& where) {
  switch (d.kind) {
    case 'b': return torch::kBool;
    case 'i':
      return d.item_size == 1   ? torch::kInt8
             : d.item_size == 2 ? torch::kInt16
             : d.item_size == 4 ? torch::kInt32
                                : torch::kInt64;
    case 'u': return d.item_size == 1 ? torch::kUInt8 : d.item_size == 2 ? torch::kInt32 : torch::kInt64;
    case 'f': return d.item_size == 2 ? torch::kHalf : d.item_size == 4 ? torch::kFloat : torch::kDouble;
    default: fail(where, "text array has no tensor type; read it as strings");
  }
}

torch::Tensor npy_bytes_to_tensor(const char* data, size_t size, const NpyDtype& dtype,
                                  const std::vector<int64_t>& shape, bool fortran_order, const std::string& where) {
  const torch::ScalarType out_type = npy_torch_type(dtype, where);
  const int64_t count = element_count(shape, where);
  check_data_size(size, count, dtype.item_size, shape, where);
  std::string buf(data, size);
  if (needs_swap(dtype)) swap_units(buf, dtype.item_size);
  // Interpret the bytes with a torch type of the same width, then widen unsigned types.
  torch::ScalarType raw_type = out_type;
  if (dtype.kind == 'b') raw_type = torch::kUInt8;  // numpy bools may hold any non-zero byte
  if (dtype.kind == 'u' && dtype.item_size == 2) raw_type = torch::kInt16;
  if (dtype.kind == 'u' && dtype.item_size == 4) raw_type = torch::kInt32;
  const auto layout_shape = fortran_order ? reversed(shape) : shape;
  torch::Tensor t = torch::from_blob(buf.data(), layout_shape, torch::TensorOptions().dtype(raw_type)).clone();
  if (dtype.kind == 'b') t = t.ne(0);
  if (dtype.kind == 'u' && dtype.item_size == 2) t = t.to(torch::kInt32).bitwise_and(0xFFFF);
  if (dtype.kind == 'u' && dtype.item_size == 4) t = t.to(torch::kInt64).bitwise_and(int64_t{0xFFFFFFFF});
  if (dtype.kind == 'u' && dtype.item_size == 8 && count > 0 && t.min().item<int64_t>() < 0) {
    fail(where, "uint64 values above 2^63-1 do not fit torch's int64");
  }
  if (fortran_order && t.dim() > 1) t = from_fortran(t);
  return t.contiguous();
}

std::vector<std::string> npy_bytes_to_strings(const char* data, size_t size, const NpyDtype& dtype,
                                              const std::vector<int64_t>& shape, bool fortran_order,
                                              const std::string& where) {
  if (!dtype.is_text()) fail(where, "expected a text array, found a numeric one");
  const int64_t count = element_count(shape, where);
  check_data_size(size, count, dtype.item_size, shape, where);
  const bool swap = dtype.kind == 'U' && needs_swap(dtype);
  std::vector<std::string> items(count);
  for (int64_t k = 0; k < count; ++k) {
    const char* p = data + k * dtype.item_size;
    std::string s;
    if (dtype.kind == 'S') {
      s.assign(p, dtype.item_size);
      s.erase(s.find_last_not_of('\0') + 1);
    } else {
      for (int64_t c = 0; c < dtype.item_size / 4; ++c) {
        unsigned char b[4];
        std::memcpy(b, p + 4 * c, 4);
        if (swap) std::reverse(b, b + 4);
        const uint32_t cp = host_is_little_endian()
                                ? (uint32_t{b[0]} | uint32_t{b[1]} << 8 | uint32_t{b[2]} << 16 | uint32_t{b[3]} << 24)
                                : (uint32_t{b[3]} | uint32_t{b[2]} << 8 | uint32_t{b[1]} << 16 | uint32_t{b[0]} << 24);
        if (cp == 0) break;  // numpy pads with NULs
        if (cp > 0x10FFFF) fail(where, "invalid unicode code point in text array");
        append_utf8(s, cp);
      }
    }
    items[k] = std::move(s);
  }
  if (fortran_order && shape.size() > 1) {
    // Element k of the file is at Fortran position k; reorder into C order through an index tensor.
    auto idx = torch::arange(count, torch::kLong).reshape(reversed(shape));
    idx = from_fortran(idx).reshape({-1});
    std::vector<std::string> c_order(count);
    const int64_t* ip = idx.data_ptr<int64_t>();
    for (int64_t k = 0; k < count; ++k) c_order[k] = items[ip[k]];
    items = std::move(c_order);
  }
  return items;
}

namespace {

// Where the data of .npy `bytes` starts (the magic, the version and the header length checked; the header itself
// need not be there yet): 8 + the length field + the header length.
uint64_t npy_data_offset(const std::string& bytes, const std::string& where) {
  if (bytes.size() < kMagicSize + 4 || bytes.compare(0, kMagicSize, kMagic, kMagicSize) != 0) {
    fail(where, "not a .npy file (no \\x93NUMPY magic at the start)");
  }
  const int major = static_cast<unsigned char>(bytes[6]);
  const int minor = static_cast<unsigned char>(bytes[7]);
  if (major < 1 || major > 3) {
    fail(where, ".npy format version " + std::to_string(major) + "." + std::to_string(minor) +
                    " is not supported (expected 1.0, 2.0 or 3.0)");
  }
  const size_t len_size = major == 1 ? 2 : 4;
  if (bytes.size() < 8 + len_size) fail(where, "truncated .npy header");
  uint64_t header_len = 0;
  for (size_t i = 0; i < len_size; ++i) header_len |= uint64_t{static_cast<unsigned char>(bytes[8 + i])} << (8 * i);
  return 8 + len_size + header_len;
}

}  // namespace

NpyHeader decode_npy_header(const std::string& bytes, const std::string& where) {
  const uint64_t data_offset = npy_data_offset(bytes, where);
  const size_t len_size = bytes[6] == 1 ? 2 : 4;
  const uint64_t header_len = data_offset - 8 - len_size;
  if (data_offset > bytes.size()) {
    fail(where, "truncated .npy header (needs " + std::to_string(header_len) + " bytes, file has " +
                    std::to_string(bytes.size() - 8 - len_size) + ")");
  }
  const Header parsed = HeaderParser(bytes.substr(8 + len_size, header_len), where).parse();
  const NpyDtype dtype = parse_npy_dtype(parsed.descr, where);
  NpyHeader h;
  h.descr = parsed.descr;
  h.shape = parsed.shape;
  h.fortran_order = parsed.fortran_order;
  h.text = dtype.is_text();
  h.data_offset = data_offset;
  return h;
}

NpyArray decode_npy(const std::string& bytes, const std::string& where) {
  const NpyHeader h = decode_npy_header(bytes, where);
  const NpyDtype dtype = parse_npy_dtype(h.descr, where);
  NpyArray a;
  a.descr = h.descr;
  a.shape = h.shape;
  const char* data = bytes.data() + h.data_offset;
  const size_t size = bytes.size() - h.data_offset;
  if (dtype.is_text()) {
    a.strings = npy_bytes_to_strings(data, size, dtype, h.shape, h.fortran_order, where);
  } else {
    a.tensor = npy_bytes_to_tensor(data, size, dtype, h.shape, h.fortran_order, where);
  }
  return a;
}

std::string npy_object_header() { return build_header("|O", {}); }

std::string encode_npy(const torch::Tensor& tensor) {
  torch::Tensor t = tensor.detach().to(torch::kCPU);
  if (t.scalar_type() == torch::kBFloat16) t = t.to(torch::kFloat);
  std::string descr;
  switch (t.scalar_type()) {
    case torch::kBool: descr = "|b1"; break;
    case torch::kUInt8: descr = "|u1"; break;
    case torch::kInt8: descr = "|i1"; break;
    case torch::kInt16: descr = "<i2"; break;
    case torch::kInt32: descr = "<i4"; break;
    case torch::kInt64: descr = "<i8"; break;
    case torch::kHalf: descr = "<f2"; break;
    case torch::kFloat: descr = "<f4"; break;
    case torch::kDouble: descr = "<f8"; break;
    default:
      throw UserError(std::string("encode_npy: tensor type ") + c10::toString(t.scalar_type()) +
                      " has no .npy equivalent here (expected bool, integer or float)");
  }
  t = t.contiguous();
  std::string out = build_header(descr, t.sizes().vec());
  const size_t item = t.element_size();
  std::string data(static_cast<const char*>(t.data_ptr()), t.numel() * item);
  if (item > 1 && !host_is_little_endian()) swap_units(data, item);
  return out + data;
}

std::string encode_npy_text(const std::string& utf8, const std::string& where) {
  // UTF-8 -> code points (numpy's 'U' is UTF-32, one unit per code point).
  std::vector<uint32_t> points;
  for (size_t i = 0; i < utf8.size();) {
    const auto b = static_cast<unsigned char>(utf8[i]);
    const int extra = b < 0x80 ? 0 : (b & 0xE0) == 0xC0 ? 1 : (b & 0xF0) == 0xE0 ? 2 : (b & 0xF8) == 0xF0 ? 3 : -1;
    if (extra < 0 || i + static_cast<size_t>(extra) >= utf8.size())
      fail(where, "text is not UTF-8 (byte " + std::to_string(i) + ")");
    uint32_t cp = extra == 0 ? b : b & (0x3F >> extra);
    for (int k = 1; k <= extra; ++k) {
      const auto c = static_cast<unsigned char>(utf8[i + k]);
      if ((c & 0xC0) != 0x80) fail(where, "text is not UTF-8 (byte " + std::to_string(i + k) + ")");
      cp = (cp << 6) | (c & 0x3F);
    }
    if (cp == 0 || cp > 0x10FFFF)
      fail(where, "text holds code point " + std::to_string(cp) + ", expected 1 to 0x10FFFF");
    points.push_back(cp);
    i += static_cast<size_t>(extra) + 1;
  }
  // numpy writes '<U1' for the empty string (one NUL unit).
  const size_t units = std::max<size_t>(1, points.size());
  std::string out = build_header("<U" + std::to_string(units), {});
  for (size_t k = 0; k < units; ++k) {
    const uint32_t cp = k < points.size() ? points[k] : 0;
    for (int byte = 0; byte < 4; ++byte) out += static_cast<char>((cp >> (8 * byte)) & 0xFF);
  }
  return out;
}

NpyArray read_npy_array(const std::string& path) { return decode_npy(fs::read_file(path), path); }

torch::Tensor read_npy(const std::string& path) {
  NpyArray a = read_npy_array(path);
  if (a.is_text()) {
    fail(path, "holds a text array (dtype '" + a.descr + "'), expected numbers; read it with read_npy_array");
  }
  return a.tensor;
}

void write_npy(const std::string& path, const torch::Tensor& tensor) {
  fs::write_file_atomic(path, encode_npy(tensor));
}

namespace {

// The entry bytes of an open zip: at most `limit` bytes from its start (the whole entry when its size is below),
// read in pieces so memory follows the bytes that really come. An allocation that fails is a UserError naming
// the entry and the size it needed.
std::string read_zip_entry(zip_t* z, zip_int64_t i, const zip_stat_t& st, const std::string& where,
                           zip_uint64_t limit) {
  zip_file_t* f = zip_fopen_index(z, i, 0);
  if (!f) fail(where, std::string("cannot open zip entry: ") + zip_strerror(z));
  const zip_uint64_t want = std::min(st.size, limit);
  std::string bytes;
  zip_int64_t got = 0;
  std::string ferr;
  try {
    while (static_cast<zip_uint64_t>(bytes.size()) < want) {
      const size_t piece = static_cast<size_t>(std::min<zip_uint64_t>(want - bytes.size(), 1u << 20));
      const size_t at = bytes.size();
      bytes.resize(at + piece);
      got = zip_fread(f, bytes.data() + at, piece);
      if (got < 0) {
        ferr = zip_file_strerror(f);
        break;
      }
      bytes.resize(at + static_cast<size_t>(got));
      if (got == 0) break;
    }
  } catch (const std::bad_alloc&) {
    zip_fclose(f);
    fail(where, "cannot allocate memory for this entry's " + std::to_string(st.size) + " bytes");
  }
  zip_fclose(f);  // also checks the CRC of what was read (of a whole entry)
  if (got < 0) fail(where, "cannot decompress zip entry: " + ferr);
  if (static_cast<zip_uint64_t>(bytes.size()) != want)
    fail(where, "truncated zip entry (" + std::to_string(bytes.size()) + " of " + std::to_string(st.size) + " bytes)");
  return bytes;
}

// Every entry of a zip archive (`kind`: what the file should be, for the message), in archive order:
// fn(zip, index, stat, name, where) with the archive open.
template <class Fn>
void for_each_zip_entry(const std::string& path, const std::string& kind, Fn&& fn) {
  if (!fs::exists(path)) fail(path, "no such file");
  int code = 0;
  ZipPtr z(zip_open(path.c_str(), ZIP_RDONLY, &code));
  if (!z) fail(path, "not a readable " + kind + " (zip) archive: " + zip_open_error(code));
  const zip_int64_t n = zip_get_num_entries(z.get(), 0);
  for (zip_int64_t i = 0; i < n; ++i) {
    zip_stat_t st;
    zip_stat_init(&st);
    if (zip_stat_index(z.get(), i, 0, &st) != 0) fail(path, "cannot read zip entry " + std::to_string(i));
    const std::string name = st.name ? st.name : "";
    if (!name.empty() && name.back() == '/') continue;  // a directory entry
    const std::string where = path + ": " + name;
    if (!(st.valid & ZIP_STAT_SIZE)) fail(where, "zip entry has no size");
    // The header's sizes are claims: deflate expands at most 1032:1 and a stored entry not at all (a 180-byte
    // npz claiming 2 GB took 2.26 GB).
    if (st.valid & ZIP_STAT_COMP_SIZE) {
      const bool stored = (st.valid & ZIP_STAT_COMP_METHOD) && st.comp_method == ZIP_CM_STORE;
      const zip_uint64_t most = stored ? st.comp_size : st.comp_size * 1032 + 1024;
      if (st.size > most)
        fail(where, "zip entry claims " + std::to_string(st.size) + " bytes from " + std::to_string(st.comp_size) +
                        " compressed; expected at most " + std::to_string(most) + " (corrupt archive)");
    }
    fn(z.get(), i, st, name, where);
  }
}

}  // namespace

std::map<std::string, std::string> read_zip_entries(const std::string& path, const std::string& kind,
                                                    const std::function<bool(const std::string&)>& wanted) {
  std::map<std::string, std::string> out;
  for_each_zip_entry(path, kind,
                     [&](zip_t* z, zip_int64_t i, const zip_stat_t& st, const std::string& name,
                         const std::string& where) {
                       if (wanted(name)) out[name] = read_zip_entry(z, i, st, where, st.size);
                     });
  return out;
}

std::map<std::string, NpyArray> read_npz_arrays(const std::string& path) {
  std::map<std::string, NpyArray> out;
  for_each_zip_entry(
      path, ".npz",
      [&](zip_t* z, zip_int64_t i, const zip_stat_t& st, const std::string& name, const std::string& where) {
        const std::string bytes = read_zip_entry(z, i, st, where, st.size);
        try {
          out[strip_npy_suffix(name)] = decode_npy(bytes, where);
        } catch (const std::bad_alloc&) {
          fail(where, "cannot allocate memory for the array of this entry (" + std::to_string(st.size) + " bytes)");
        } catch (const c10::Error& e) {
          // LibTorch's allocator: "DefaultCPUAllocator: can't allocate memory: you tried to allocate N bytes".
          const std::string what = e.what_without_backtrace();
          if (what.find("allocate") == std::string::npos) throw;
          fail(where, "cannot allocate memory for the array of this entry (" + std::to_string(st.size) + " bytes)");
        }
      });
  return out;
}

std::map<std::string, NpyHeader> read_npz_headers(const std::string& path, uint64_t text_bytes) {
  std::map<std::string, NpyHeader> out;
  for_each_zip_entry(
      path, ".npz",
      [&](zip_t* z, zip_int64_t i, const zip_stat_t& st, const std::string& name, const std::string& where) {
        // The header only (at most 1 MiB; numpy writes a few hundred bytes), never the data of a numeric entry.
        const uint64_t data_offset = npy_data_offset(read_zip_entry(z, i, st, where, kMagicSize + 6), where);
        if (data_offset > (1u << 20) + 12)
          fail(where, ".npy header of " + std::to_string(data_offset) + " bytes (expected at most 1 MiB)");
        NpyHeader h = decode_npy_header(read_zip_entry(z, i, st, where, data_offset), where);
        h.bytes = st.size;
        if (h.text && st.size <= text_bytes)
          h.strings = decode_npy(read_zip_entry(z, i, st, where, st.size), where).strings;
        out[strip_npy_suffix(name)] = std::move(h);
      });
  return out;
}

std::map<std::string, torch::Tensor> read_npz(const std::string& path) {
  std::map<std::string, torch::Tensor> out;
  for (auto& kv : read_npz_arrays(path)) {
    if (!kv.second.is_text()) out[kv.first] = kv.second.tensor;
  }
  return out;
}

std::map<std::string, std::vector<std::string>> read_npz_strings(const std::string& path) {
  std::map<std::string, std::vector<std::string>> out;
  for (auto& kv : read_npz_arrays(path)) {
    if (kv.second.is_text()) out[kv.first] = std::move(kv.second.strings);
  }
  return out;
}

void write_npz(const std::string& path, const std::map<std::string, torch::Tensor>& arrays,
               const std::map<std::string, std::string>& texts) {
  // Every entry's .npy bytes first (nothing is created when one cannot be encoded).
  std::map<std::string, std::string> entries;
  for (const auto& kv : arrays) entries[kv.first] = encode_npy(kv.second);
  for (const auto& kv : texts) {
    if (arrays.count(kv.first)) fail(path, "entry '" + kv.first + "' given as an array and as text, expected one");
    entries[kv.first] = encode_npy_text(kv.second, path + ": " + kv.first);
  }
  if (entries.empty()) {
    // libzip writes nothing for an archive without entries; numpy writes the bare end-of-directory record.
    std::string eocd("PK\x05\x06", 4);
    eocd.append(18, '\0');
    fs::write_file_atomic(path, eocd);
    return;
  }
  const std::string tmp = path + ".tmp-" + std::to_string(::getpid());
  std::error_code ec;
  std::filesystem::remove(tmp, ec);
  int code = 0;
  ZipPtr z(zip_open(tmp.c_str(), ZIP_CREATE | ZIP_TRUNCATE, &code));
  if (!z) fail(path, "cannot create archive: " + zip_open_error(code));
  // libzip reads the sources at zip_close, so the encoded bytes (in `entries`) must live until then.
  for (const auto& kv : entries) {
    const std::string& b = kv.second;
    zip_source_t* src = zip_source_buffer(z.get(), b.data(), b.size(), 0);
    if (!src) fail(path, std::string("cannot add entry '") + kv.first + "': " + zip_strerror(z.get()));
    const zip_int64_t idx =
        zip_file_add(z.get(), (kv.first + ".npy").c_str(), src, ZIP_FL_OVERWRITE | ZIP_FL_ENC_UTF_8);
    if (idx < 0) {
      zip_source_free(src);
      fail(path, "cannot add entry '" + kv.first + "': " + zip_strerror(z.get()));
    }
    if (zip_set_file_compression(z.get(), idx, ZIP_CM_DEFLATE, 6) != 0) {
      fail(path, "cannot set compression for '" + kv.first + "': " + zip_strerror(z.get()));
    }
    // A fixed entry time (DOS 1980-01-01 00:00) so the same arrays always give the same bytes.
    if (zip_file_set_dostime(z.get(), static_cast<zip_uint64_t>(idx), 0, 0x21, 0) != 0) {
      fail(path, "cannot set the time of '" + kv.first + "': " + zip_strerror(z.get()));
    }
  }
  if (zip_close(z.get()) != 0) {
    const std::string msg = zip_strerror(z.get());
    std::filesystem::remove(tmp, ec);
    fail(path, "cannot write archive: " + msg);
  }
  z.release();  // closed successfully: zip_close freed it
  std::filesystem::rename(tmp, path, ec);
  if (ec) {
    const std::string why = ec.message();  // before remove() overwrites ec
    std::filesystem::remove(tmp, ec);
    fail(path, "cannot rename temporary file into place: " + why);
  }
}

const torch::Tensor& require(const std::map<std::string, torch::Tensor>& arrays, const std::string& key,
                             const std::string& path) {
  const auto it = arrays.find(key);
  if (it == arrays.end()) {
    fail(path, "no numeric array '" + key + "' (arrays present: " + key_list(arrays) + ")");
  }
  return it->second;
}

const NpyArray& require(const std::map<std::string, NpyArray>& arrays, const std::string& key,
                        const std::string& path) {
  const auto it = arrays.find(key);
  if (it == arrays.end()) fail(path, "no array '" + key + "' (arrays present: " + key_list(arrays) + ")");
  return it->second;
}

}  // namespace ude2::io
