// The pickle writer of io/pickle.h (encode_pickle, write_npy_object).
#include <cstring>

#include <torch/torch.h>

#include "core/error.h"
#include "core/fs.h"
#include "io/npy.h"
#include "io/pickle.h"

namespace ude2::io {

namespace {

class Writer {
 public:
  std::string out = std::string("\x80\x03", 2);  // PROTO 3

  void value(const PickleValue& v) {
    switch (v.kind()) {
      case PickleValue::Kind::none: out += 'N'; break;
      case PickleValue::Kind::boolean: out += std::get<bool>(v.value) ? '\x88' : '\x89'; break;
      case PickleValue::Kind::integer: integer(std::get<int64_t>(v.value)); break;
      case PickleValue::Kind::floating: floating(std::get<double>(v.value)); break;
      case PickleValue::Kind::string: text(std::get<std::string>(v.value)); break;
      case PickleValue::Kind::bytes: bytes(std::get<PickleBytes>(v.value).data); break;
      case PickleValue::Kind::list: {
        out += ']';
        const auto& items = std::get<PickleList>(v.value).items;
        if (items.empty()) break;
        out += '(';
        for (const auto& x : items) value(x);
        out += 'e';  // APPENDS
        break;
      }
      case PickleValue::Kind::tuple: {
        out += '(';
        for (const auto& x : std::get<PickleTuple>(v.value).items) value(x);
        out += 't';
        break;
      }
      case PickleValue::Kind::dict: {
        out += '}';
        const auto& items = std::get<PickleDict>(v.value).items;
        if (items.empty()) break;
        out += '(';
        for (const auto& [k, x] : items) {
          value(k);
          value(x);
        }
        out += 'u';  // SETITEMS
        break;
      }
      case PickleValue::Kind::ndarray: array(std::get<torch::Tensor>(v.value)); break;
    }
  }

  void integer(int64_t i) {
    if (i >= INT32_MIN && i <= INT32_MAX) {
      out += 'J';  // BININT
      raw(static_cast<int32_t>(i));
      return;
    }
    out += '\x8a';  // LONG1: 8 little-endian two's-complement bytes
    out += '\x08';
    raw(i);
  }
  void floating(double d) {
    out += 'G';  // BINFLOAT, big-endian
    uint64_t bits;
    std::memcpy(&bits, &d, 8);
    for (int s = 56; s >= 0; s -= 8) out += static_cast<char>((bits >> s) & 0xff);
  }
  void text(const std::string& s) {
    out += 'X';  // BINUNICODE
    raw(static_cast<uint32_t>(s.size()));
    out += s;
  }
  void bytes(const std::string& s) {
    out += 'B';  // BINBYTES
    raw(static_cast<uint32_t>(s.size()));
    out += s;
  }
  void global(const char* module, const char* name) { out += std::string("c") + module + "\n" + name + "\n"; }
  // numpy.dtype(code, False, True) with its state (3, order, None, None, None, -1, -1, flags).
  void dtype(const char* code, const char* order, int64_t flags) {
    global("numpy", "dtype");
    out += '(';
    text(code);
    out += "\x89\x88";
    out += "tR(";
    integer(3);
    text(order);
    out += "NNN";
    integer(-1);
    integer(-1);
    integer(flags);
    out += "tb";
  }
  // _reconstruct(ndarray, (0,), b'b'), then BUILD with (1, shape, dtype, False, data).
  void array_head() {
    global("numpy.core.multiarray", "_reconstruct");
    out += '(';
    global("numpy", "ndarray");
    out += '(';
    integer(0);
    out += 't';
    bytes("b");
    out += "tR";
  }
  void shape(const std::vector<int64_t>& dims) {
    out += '(';
    for (auto d : dims) integer(d);
    out += 't';
  }
  void array(const torch::Tensor& tensor) {
    const auto t = tensor.detach().to(torch::kCPU).contiguous();
    const char* code = nullptr;
    switch (t.scalar_type()) {
      case torch::kBool: code = "b1"; break;
      case torch::kInt32: code = "i4"; break;
      case torch::kInt64: code = "i8"; break;
      case torch::kFloat: code = "f4"; break;
      case torch::kDouble: code = "f8"; break;
      default:
        throw UserError(std::string("encode_pickle: a tensor of ") + c10::toString(t.scalar_type()) +
                        " has no numpy form here (expected bool, int32, int64, float32 or float64)");
    }
    array_head();
    out += '(';
    integer(1);
    shape(t.sizes().vec());
    dtype(code, t.scalar_type() == torch::kBool ? "|" : "<", 0);
    out += '\x89';  // not Fortran order
    bytes(std::string(static_cast<const char*>(t.data_ptr()), t.numel() * t.element_size()));
    out += "tb";
  }
  template <class T>
  void raw(T x) {
    char b[sizeof(T)];
    std::memcpy(b, &x, sizeof(T));  // little-endian hosts (x86-64, arm64)
    out.append(b, sizeof(T));
  }
};

}  // namespace

std::string encode_pickle(const PickleValue& value) {
  Writer w;
  w.value(value);
  w.out += '.';
  return w.out;
}

void write_npy_object(const std::string& path, const PickleValue& value) {
  Writer w;
  // A 0-d object array holding `value`: np.save's pickle of np.asanyarray(value).
  w.array_head();
  w.out += '(';
  w.integer(1);
  w.shape({});
  w.dtype("O8", "|", 63);
  w.out += '\x89';
  w.out += ']';  // the object array's state is the list of its elements
  w.value(value);
  w.out += 'a';  // APPEND
  w.out += "tb.";
  fs::write_file_atomic(path, npy_object_header() + w.out);
}

}  // namespace ude2::io
