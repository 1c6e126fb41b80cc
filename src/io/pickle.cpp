#include "io/pickle.h"

#include <cstring>
#include <memory>
#include <torch/torch.h>
#include <unordered_map>

#include "core/error.h"
#include "core/fs.h"
#include "io/npy.h"

namespace ude2::io {

namespace {

// The few callables a data pickle may name. They are interpreted here; nothing is imported or called.
// torch.save files (parse_torch_pickle) may also name the tensor rebuilders, OrderedDict and the storage types.
enum class Global {
  reconstruct,
  ndarray,
  dtype,
  scalar,
  codecs_encode,
  rebuild_tensor,
  rebuild_parameter,
  ordered_dict,
  storage_type
};

// torch.<Name>Storage -> its element type.
bool torch_storage_type(const std::string& name, torch::ScalarType* out) {
  static const std::pair<const char*, torch::ScalarType> types[] = {
      {"FloatStorage", torch::kFloat32},     {"DoubleStorage", torch::kFloat64}, {"HalfStorage", torch::kFloat16},
      {"BFloat16Storage", torch::kBFloat16}, {"LongStorage", torch::kInt64},     {"IntStorage", torch::kInt32},
      {"ShortStorage", torch::kInt16},       {"CharStorage", torch::kInt8},      {"ByteStorage", torch::kUInt8},
      {"BoolStorage", torch::kBool}};
  for (const auto& [n, t] : types)
    if (name == n) return *out = t, true;
  return false;
}

bool lookup_torch_global(const std::string& module, const std::string& name, Global* out) {
  torch::ScalarType t;
  if (module == "torch._utils" && name == "_rebuild_tensor_v2") *out = Global::rebuild_tensor;
  else if (module == "torch._utils" && name == "_rebuild_parameter") *out = Global::rebuild_parameter;
  else if (module == "collections" && name == "OrderedDict") *out = Global::ordered_dict;
  else if (module == "torch" && torch_storage_type(name, &t)) *out = Global::storage_type;
  else return false;
  return true;
}

bool lookup_global(const std::string& module, const std::string& name, Global* out) {
  const bool multiarray = module == "numpy.core.multiarray" || module == "numpy._core.multiarray";
  if (multiarray && name == "_reconstruct") *out = Global::reconstruct;
  else if (multiarray && name == "scalar") *out = Global::scalar;
  else if (module == "numpy" && name == "ndarray") *out = Global::ndarray;
  else if (module == "numpy" && name == "dtype") *out = Global::dtype;
  else if (module == "_codecs" && name == "encode") *out = Global::codecs_encode;
  else return false;
  return true;
}

// The unpickler's working objects. Containers are shared (the memo and the stack refer to one list that
// APPENDS then fills), so they live behind shared_ptr and become a value tree at STOP.
struct Node;
using NodePtr = std::shared_ptr<Node>;

struct Node {
  enum class Type {
    none,
    boolean,
    integer,
    floating,
    string,
    bytes,
    list,
    tuple,
    dict,
    ndarray,
    strings,
    global,
    dtype,
    pending_array,
    storage  // torch.save: a storage named by a persistent id (tensor: its flat elements)
  };
  Type type = Type::none;
  bool b = false;
  int64_t i = 0;
  double f = 0;
  std::string s;                    // string, bytes; dtype: its name ("f8"); global: "module.name"
  std::vector<NodePtr> items;       // list, tuple; dict: key, value, key, value, ...
  torch::Tensor tensor;             // ndarray
  std::vector<std::string> strs;    // a text ndarray, flattened
  bool zero_dim = false;            // strings: came from a 0-d array (becomes a plain string)
  Global global = Global::ndarray;  // global
  char byte_order = '=';            // dtype (set by its BUILD)

  Node() = default;
  Node(const Node&) = delete;
  Node& operator=(const Node&) = delete;
  // A chain of 200,000 nested lists would be released one stack frame per level (a stack overflow): the
  // children whose last owner this is are released here, iteratively.
  ~Node() {
    std::vector<NodePtr> pending = std::move(items);
    while (!pending.empty()) {
      NodePtr n = std::move(pending.back());
      pending.pop_back();
      if (n && n.use_count() == 1) {
        for (auto& c : n->items) pending.push_back(std::move(c));
        n->items.clear();
      }
    }
  }
};

NodePtr new_node(Node::Type t) {
  auto n = std::make_shared<Node>();
  n->type = t;
  return n;
}

const char* node_type_name(Node::Type t) {
  switch (t) {
    case Node::Type::none: return "None";
    case Node::Type::boolean: return "bool";
    case Node::Type::integer: return "int";
    case Node::Type::floating: return "float";
    case Node::Type::string: return "str";
    case Node::Type::bytes: return "bytes";
    case Node::Type::list: return "list";
    case Node::Type::tuple: return "tuple";
    case Node::Type::dict: return "dict";
    case Node::Type::ndarray: return "ndarray";
    case Node::Type::strings: return "text ndarray";
    case Node::Type::global: return "global";
    case Node::Type::dtype: return "dtype";
    case Node::Type::pending_array: return "ndarray (without state)";
    case Node::Type::storage: return "torch storage";
  }
  return "?";
}

const char* opcode_name(unsigned char op) {
  switch (op) {
    case 0x80: return "PROTO";
    case 0x95: return "FRAME";
    case '}': return "EMPTY_DICT";
    case ']': return "EMPTY_LIST";
    case ')': return "EMPTY_TUPLE";
    case 0x8f: return "EMPTY_SET";
    case '(': return "MARK";
    case 'a': return "APPEND";
    case 'e': return "APPENDS";
    case 's': return "SETITEM";
    case 'u': return "SETITEMS";
    case 0x90: return "ADDITEMS";
    case 0x91: return "FROZENSET";
    case 't': return "TUPLE";
    case 0x85: return "TUPLE1";
    case 0x86: return "TUPLE2";
    case 0x87: return "TUPLE3";
    case 'l': return "LIST";
    case 'd': return "DICT";
    case 'N': return "NONE";
    case 0x88: return "NEWTRUE";
    case 0x89: return "NEWFALSE";
    case 'J': return "BININT";
    case 'K': return "BININT1";
    case 'M': return "BININT2";
    case 'I': return "INT";
    case 'L': return "LONG";
    case 0x8a: return "LONG1";
    case 0x8b: return "LONG4";
    case 'G': return "BINFLOAT";
    case 'F': return "FLOAT";
    case 'X': return "BINUNICODE";
    case 0x8c: return "SHORT_BINUNICODE";
    case 0x8d: return "BINUNICODE8";
    case 'V': return "UNICODE";
    case 'B': return "BINBYTES";
    case 'C': return "SHORT_BINBYTES";
    case 0x8e: return "BINBYTES8";
    case 0x96: return "BYTEARRAY8";
    case 'T': return "BINSTRING";
    case 'U': return "SHORT_BINSTRING";
    case 'S': return "STRING";
    case 0x94: return "MEMOIZE";
    case 'p': return "PUT";
    case 'q': return "BINPUT";
    case 'r': return "LONG_BINPUT";
    case 'g': return "GET";
    case 'h': return "BINGET";
    case 'j': return "LONG_BINGET";
    case 'c': return "GLOBAL";
    case 0x93: return "STACK_GLOBAL";
    case 'R': return "REDUCE";
    case 'b': return "BUILD";
    case '.': return "STOP";
    case '0': return "POP";
    case '1': return "POP_MARK";
    case '2': return "DUP";
    case 0x81: return "NEWOBJ";
    case 0x92: return "NEWOBJ_EX";
    case 'i': return "INST";
    case 'o': return "OBJ";
    case 'P': return "PERSID";
    case 'Q': return "BINPERSID";
    case 0x82: return "EXT1";
    case 0x83: return "EXT2";
    case 0x84: return "EXT4";
    case 0x97: return "NEXT_BUFFER";
    case 0x98: return "READONLY_BUFFER";
    default: return "?";
  }
}

// UTF-8 -> code points <= 255 (the latin-1 bytes of _codecs.encode(s, 'latin1')); false if one is larger.
bool utf8_to_latin1(const std::string& s, std::string* out) {
  out->clear();
  for (size_t i = 0; i < s.size(); ++i) {
    const auto c = static_cast<unsigned char>(s[i]);
    if (c < 0x80) {
      *out += static_cast<char>(c);
    } else if ((c & 0xE0) == 0xC0 && i + 1 < s.size()) {
      const unsigned cp = ((c & 0x1F) << 6) | (static_cast<unsigned char>(s[i + 1]) & 0x3F);
      if (cp > 0xFF) return false;
      *out += static_cast<char>(cp);
      ++i;
    } else {
      return false;
    }
  }
  return true;
}

class Unpickler {
 public:
  Unpickler(const std::string& bytes, const std::string& name, const TorchStorageLoader* torch = nullptr,
            size_t start = 0)
      : b_(bytes), name_(name), torch_(torch), pos_(start) {}
  // A pickle may hold cycles (a list that contains itself through the memo, as Python writes a recursive
  // structure): shared_ptr alone would leak them. Every node made is known here; at the end each one's
  // children are cut, so every cycle is broken and nothing is released recursively.
  ~Unpickler() {
    std::vector<NodePtr> alive;
    for (const auto& w : made_)
      if (auto n = w.lock()) alive.push_back(std::move(n));
    made_.clear();
    std::vector<NodePtr> children;
    for (auto& n : alive) {
      for (auto& c : n->items) children.push_back(std::move(c));
      n->items.clear();
    }
  }

  PickleValue run() {
    while (true) {
      if (pos_ >= b_.size()) fail_at(pos_, "truncated pickle: the data ends before STOP");
      op_pos_ = pos_;
      op_ = static_cast<unsigned char>(b_[pos_++]);
      if (op_ == '.') break;
      step();
    }
    if (stack_.empty()) fail_at(op_pos_, "corrupt pickle: STOP with an empty stack");
    if (!marks_.empty()) fail_at(op_pos_, "corrupt pickle: STOP inside an unclosed MARK");
    return convert(*stack_.back(), 0);
  }
  // Where the pickle ended: the byte after its STOP (after run()).
  size_t end() const { return pos_; }

 private:
  [[noreturn]] void fail_at(size_t offset, const std::string& what) const {
    throw UserError(name_ + ": byte " + std::to_string(offset) + ": " + what);
  }
  [[noreturn]] void corrupt(const std::string& what) const {
    fail_at(op_pos_, std::string("corrupt pickle: ") + what + " (opcode " + opcode_name(op_) + ")");
  }

  // ---- reading the byte stream

  const char* take(uint64_t n) {
    if (n > b_.size() - pos_) {
      fail_at(op_pos_, std::string("truncated pickle: opcode ") + opcode_name(op_) + " needs " + std::to_string(n) +
                           " more bytes at byte " + std::to_string(pos_) + ", only " +
                           std::to_string(b_.size() - pos_) + " left");
    }
    const char* p = b_.data() + pos_;
    pos_ += n;
    return p;
  }
  uint64_t read_le(int n) {
    const char* p = take(n);
    uint64_t v = 0;
    for (int k = 0; k < n; ++k) v |= uint64_t{static_cast<unsigned char>(p[k])} << (8 * k);
    return v;
  }
  std::string read_line() {
    const size_t end = b_.find('\n', pos_);
    if (end == std::string::npos) {
      fail_at(op_pos_, std::string("truncated pickle: opcode ") + opcode_name(op_) + " has no terminating newline");
    }
    std::string line = b_.substr(pos_, end - pos_);
    pos_ = end + 1;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    return line;
  }
  int64_t parse_decimal(const std::string& text) const {
    std::string t = text;
    if (!t.empty() && t.back() == 'L') t.pop_back();  // protocol 0 longs end with 'L'
    try {
      size_t used = 0;
      const long long v = std::stoll(t, &used);
      if (used != t.size()) throw std::invalid_argument("");
      return v;
    } catch (const std::out_of_range&) {
      corrupt("integer " + text + " does not fit 64 bits");
    } catch (const std::exception&) {
      corrupt("bad integer literal '" + text + "'");
    }
  }
  // Little-endian two's complement of n bytes (LONG1/LONG4).
  int64_t read_long(uint64_t n) {
    const char* p = take(n);
    if (n == 0) return 0;
    const bool negative = static_cast<unsigned char>(p[n - 1]) & 0x80;
    for (uint64_t k = 8; k < n; ++k) {
      if (static_cast<unsigned char>(p[k]) != (negative ? 0xFF : 0x00)) corrupt("integer does not fit 64 bits");
    }
    uint64_t v = negative ? ~uint64_t{0} : 0;
    for (uint64_t k = 0; k < std::min<uint64_t>(n, 8); ++k) {
      v &= ~(uint64_t{0xFF} << (8 * k));
      v |= uint64_t{static_cast<unsigned char>(p[k])} << (8 * k);
    }
    if (n >= 8 && (static_cast<int64_t>(v) < 0) != negative) corrupt("integer does not fit 64 bits");
    return static_cast<int64_t>(v);
  }

  // ---- the stack

  void push(NodePtr n) { stack_.push_back(std::move(n)); }
  NodePtr pop() {
    if (stack_.empty() || (!marks_.empty() && stack_.size() <= marks_.back())) corrupt("stack underflow");
    NodePtr n = std::move(stack_.back());
    stack_.pop_back();
    return n;
  }
  NodePtr& top() {
    if (stack_.empty() || (!marks_.empty() && stack_.size() <= marks_.back())) corrupt("stack underflow");
    return stack_.back();
  }
  std::vector<NodePtr> pop_mark() {
    if (marks_.empty()) corrupt("no MARK before this opcode");
    const size_t m = marks_.back();
    marks_.pop_back();
    std::vector<NodePtr> items(stack_.begin() + m, stack_.end());
    stack_.resize(m);
    return items;
  }
  NodePtr make(Node::Type t) {
    NodePtr n = new_node(t);
    made_.push_back(n);
    return n;
  }
  NodePtr scalar(Node::Type t) { return make(t); }
  NodePtr integer(int64_t v) {
    auto n = make(Node::Type::integer);
    n->i = v;
    return n;
  }
  NodePtr text(Node::Type t, const char* p, uint64_t len) {
    auto n = make(t);
    n->s.assign(p, len);
    return n;
  }
  NodePtr tuple_of(std::vector<NodePtr> items) {
    auto n = make(Node::Type::tuple);
    n->items = std::move(items);
    return n;
  }
  void memo_put(uint64_t key) {
    if (stack_.empty()) corrupt("stack underflow");
    memo_[key] = stack_.back();
  }
  void memo_get(uint64_t key) {
    const auto it = memo_.find(key);
    if (it == memo_.end()) corrupt("memo entry " + std::to_string(key) + " was never stored");
    push(it->second);
  }
  void append_to(const NodePtr& target, std::vector<NodePtr> items) {
    if (target->type != Node::Type::list) corrupt(std::string("cannot append to a ") + node_type_name(target->type));
    for (auto& it : items) target->items.push_back(std::move(it));
  }
  void set_items(const NodePtr& target, std::vector<NodePtr> kv) {
    if (target->type != Node::Type::dict) corrupt(std::string("cannot set items of a ") + node_type_name(target->type));
    if (kv.size() % 2 != 0) corrupt("odd number of items for a dict");
    for (auto& it : kv) target->items.push_back(std::move(it));
  }

  void push_global(const std::string& module, const std::string& name) {
    Global g;
    if (!lookup_global(module, name, &g) && !(torch_ && lookup_torch_global(module, name, &g))) {
      fail_at(op_pos_, "refusing global '" + module + "." + name + "': only " +
                           (torch_ ? "tensors, state dicts" : "numpy arrays") +
                           " and plain data are read from pickles (nothing in a pickle is run)");
    }
    auto n = make(Node::Type::global);
    n->global = g;
    n->s = module + "." + name;
    push(n);
  }

  // ---- numpy reconstruction

  static std::vector<int64_t> shape_of(const Node& n, bool* ok) {
    std::vector<int64_t> shape;
    *ok = n.type == Node::Type::tuple || n.type == Node::Type::list;
    if (!*ok) return shape;
    for (const auto& d : n.items) {
      if (d->type != Node::Type::integer || d->i < 0) {
        *ok = false;
        return shape;
      }
      shape.push_back(d->i);
    }
    return shape;
  }

  std::string where() const { return name_ + ": byte " + std::to_string(op_pos_); }

  NpyDtype dtype_of(const Node& d) {
    if (d.type != Node::Type::dtype) corrupt(std::string("expected a numpy dtype, found a ") + node_type_name(d.type));
    std::string descr = d.s;
    if (!descr.empty() && std::strchr("<>|=", descr[0])) descr = descr.substr(1);
    return parse_npy_dtype(std::string(1, d.byte_order) + descr, where());
  }

  // The array from raw bytes, or its strings for a text dtype.
  void fill_array(Node& target, const NpyDtype& dtype, const std::vector<int64_t>& shape, bool fortran,
                  const Node& raw) {
    if (raw.type == Node::Type::list) {
      corrupt("object arrays (dtype O) are pickled Python objects and are not read");
    }
    if (raw.type != Node::Type::bytes && raw.type != Node::Type::string) {
      corrupt(std::string("ndarray data must be bytes, found a ") + node_type_name(raw.type));
    }
    if (dtype.is_text()) {
      target.type = Node::Type::strings;
      target.strs = npy_bytes_to_strings(raw.s.data(), raw.s.size(), dtype, shape, fortran, where());
      target.zero_dim = shape.empty();
    } else {
      target.type = Node::Type::ndarray;
      target.tensor = npy_bytes_to_tensor(raw.s.data(), raw.s.size(), dtype, shape, fortran, where());
    }
  }

  NodePtr reduce(const Node& callable, const Node& args) {
    if (callable.type != Node::Type::global) {
      corrupt(std::string("REDUCE of a ") + node_type_name(callable.type) + ", expected an allowed global");
    }
    if (args.type != Node::Type::tuple) corrupt("REDUCE arguments must be a tuple");
    const auto& a = args.items;
    switch (callable.global) {
      case Global::reconstruct: {
        // _reconstruct(ndarray, (0,), b'b'): an empty array that BUILD then fills.
        if (a.empty() || a[0]->type != Node::Type::global || a[0]->global != Global::ndarray) {
          corrupt("_reconstruct expects numpy.ndarray as its first argument");
        }
        return make(Node::Type::pending_array);
      }
      case Global::dtype: {
        // dtype('f8', False, True): the byte order comes in BUILD's state.
        if (a.empty() || a[0]->type != Node::Type::string) corrupt("numpy.dtype expects a type name");
        auto n = make(Node::Type::dtype);
        n->s = a[0]->s;
        return n;
      }
      case Global::scalar: {
        // scalar(dtype, raw bytes): a numpy scalar such as np.float64(1.5).
        if (a.size() != 2) corrupt("numpy scalar expects (dtype, bytes)");
        auto n = make(Node::Type::ndarray);
        fill_array(*n, dtype_of(*a[0]), {}, false, *a[1]);
        return n;
      }
      case Global::codecs_encode: {
        // Protocol 2 writes bytes as _codecs.encode(text, 'latin1').
        if (a.size() != 2 || a[0]->type != Node::Type::string || a[1]->type != Node::Type::string) {
          corrupt("_codecs.encode expects (str, encoding)");
        }
        if (a[1]->s != "latin1" && a[1]->s != "latin-1") corrupt("_codecs.encode: only latin1 is supported");
        auto n = make(Node::Type::bytes);
        if (!utf8_to_latin1(a[0]->s, &n->s)) corrupt("_codecs.encode: text is not latin-1");
        return n;
      }
      case Global::rebuild_tensor: return rebuild_tensor(a);
      case Global::rebuild_parameter: {
        // _rebuild_parameter(data, requires_grad, backward_hooks): the tensor itself.
        if (a.empty() || a[0]->type != Node::Type::ndarray) corrupt("_rebuild_parameter expects a tensor");
        return a[0];
      }
      case Global::ordered_dict: {
        if (!a.empty()) corrupt("OrderedDict is rebuilt empty, then filled by SETITEMS");
        return make(Node::Type::dict);
      }
      case Global::storage_type: corrupt("a torch storage type is not called");
      case Global::ndarray: break;
    }
    corrupt("numpy.ndarray cannot be called directly");
  }

  // ---- torch.save: storages by persistent id, tensors as views of them

  // ('storage', torch.<T>Storage, key, location, numel[, view metadata]) -> the storage the loader gives.
  NodePtr storage(const Node& pid) {
    const auto& p = pid.items;
    if (pid.type != Node::Type::tuple || p.size() < 5 || p[0]->type != Node::Type::string || p[0]->s != "storage" ||
        p[1]->type != Node::Type::global || p[1]->global != Global::storage_type || p[2]->type != Node::Type::string ||
        p[4]->type != Node::Type::integer || p[4]->i < 0) {
      corrupt("a persistent id must be ('storage', torch.<T>Storage, key, location, numel)");
    }
    if (p.size() > 5 && p[5]->type != Node::Type::none)
      corrupt("storage views (legacy view metadata) are not supported");
    torch::ScalarType type;
    torch_storage_type(p[1]->s.substr(p[1]->s.rfind('.') + 1), &type);
    auto n = make(Node::Type::storage);
    n->s = p[2]->s;
    n->tensor = (*torch_)(p[2]->s, type, p[4]->i);
    if (!n->tensor.defined() || n->tensor.dim() != 1 || n->tensor.numel() != p[4]->i || n->tensor.scalar_type() != type)
      corrupt("storage " + quote(p[2]->s) + " could not be loaded with " + std::to_string(p[4]->i) + " elements");
    return n;
  }

  // _rebuild_tensor_v2(storage, offset, size, stride, requires_grad, hooks[, metadata]): the elements the view
  // reads, copied (contiguous); UserError for a view outside its storage.
  NodePtr rebuild_tensor(const std::vector<NodePtr>& a) {
    if (a.size() < 4 || a[0]->type != Node::Type::storage || a[1]->type != Node::Type::integer)
      corrupt("_rebuild_tensor_v2 expects (storage, offset, size, stride, ...)");
    bool ok_size = false, ok_stride = false;
    const auto size = shape_of(*a[2], &ok_size);
    const auto stride = shape_of(*a[3], &ok_stride);
    if (!ok_size || !ok_stride || size.size() != stride.size())
      corrupt("_rebuild_tensor_v2: size and stride must be tuples of non-negative ints of one length");
    const int64_t numel = a[0]->tensor.numel(), offset = a[1]->i;
    int64_t last = offset, count = 1;
    for (size_t d = 0; d < size.size(); ++d) {
      count *= size[d];
      if (size[d] > 0) last += (size[d] - 1) * stride[d];
    }
    if (offset < 0 || (count > 0 && last >= numel))
      corrupt("tensor of size " + std::string(c10::str(c10::IntArrayRef(size))) + " at offset " +
              std::to_string(offset) + " reads past its storage " + quote(a[0]->s) + " of " + std::to_string(numel) +
              " elements");
    auto n = make(Node::Type::ndarray);
    n->tensor = a[0]->tensor.as_strided(size, stride, offset).contiguous().clone();
    return n;
  }

  void build(Node& target, const Node& state) {
    if (torch_ && target.type == Node::Type::dict && state.type == Node::Type::dict) return;  // a state dict's
    // attributes (_metadata: the modules' versions) are not data
    if (target.type == Node::Type::dtype) {
      // (version, byteorder, subarray, names, fields, elsize, alignment, flags[, metadata])
      if (state.type != Node::Type::tuple || state.items.size() < 4 || state.items[1]->type != Node::Type::string ||
          state.items[1]->s.size() != 1) {
        corrupt("unexpected numpy dtype state");
      }
      if (state.items[2]->type != Node::Type::none || state.items[3]->type != Node::Type::none) {
        corrupt("structured or sub-array dtypes are not supported");
      }
      target.byte_order = state.items[1]->s[0];
      return;
    }
    if (target.type == Node::Type::pending_array) {
      // (version, shape, dtype, is_fortran, raw data) or, from old numpy, the same without the version.
      if (state.type != Node::Type::tuple || (state.items.size() != 5 && state.items.size() != 4)) {
        corrupt("unexpected ndarray state (expected (version, shape, dtype, fortran, data))");
      }
      const size_t o = state.items.size() == 5 ? 1 : 0;
      bool ok = false;
      const auto shape = shape_of(*state.items[o], &ok);
      if (!ok) corrupt("ndarray shape must be a tuple of non-negative ints");
      const NpyDtype dtype = dtype_of(*state.items[o + 1]);
      const Node& fortran = *state.items[o + 2];
      if (fortran.type != Node::Type::boolean && fortran.type != Node::Type::integer) {
        corrupt("ndarray fortran flag must be a bool");
      }
      const bool is_fortran = fortran.type == Node::Type::boolean ? fortran.b : fortran.i != 0;
      fill_array(target, dtype, shape, is_fortran, *state.items[o + 3]);
      return;
    }
    corrupt(std::string("BUILD on a ") + node_type_name(target.type) + " is not supported");
  }

  // ---- one opcode

  void step() {
    switch (op_) {
      case 0x80: {  // PROTO
        const auto v = read_le(1);
        if (v > 5) fail_at(op_pos_, "unsupported pickle protocol " + std::to_string(v) + " (expected 2 to 5)");
        break;
      }
      case 0x95: {  // FRAME: a length prefix for buffering; the opcodes inside are read as usual
        const uint64_t n = read_le(8);
        if (n > b_.size() - pos_) {
          fail_at(op_pos_, "truncated pickle: frame of " + std::to_string(n) + " bytes, only " +
                               std::to_string(b_.size() - pos_) + " left");
        }
        break;
      }
      case '}': push(make(Node::Type::dict)); break;
      case ']': push(make(Node::Type::list)); break;
      case 0x8f: push(make(Node::Type::list)); break;  // EMPTY_SET: sets become lists
      case ')': push(make(Node::Type::tuple)); break;
      case '(': marks_.push_back(stack_.size()); break;
      case 'a': {
        auto v = pop();
        append_to(top(), {std::move(v)});
        break;
      }
      case 'e':
      case 0x90: {  // APPENDS, ADDITEMS
        auto items = pop_mark();
        append_to(top(), std::move(items));
        break;
      }
      case 's': {
        auto v = pop();
        auto k = pop();
        set_items(top(), {std::move(k), std::move(v)});
        break;
      }
      case 'u': {
        auto kv = pop_mark();
        set_items(top(), std::move(kv));
        break;
      }
      case 0x91: {  // FROZENSET
        auto n = make(Node::Type::list);
        n->items = pop_mark();
        push(n);
        break;
      }
      case 't': push(tuple_of(pop_mark())); break;
      case 0x85: {
        auto a = pop();
        push(tuple_of({a}));
        break;
      }
      case 0x86: {
        auto b = pop();
        auto a = pop();
        push(tuple_of({a, b}));
        break;
      }
      case 0x87: {
        auto c = pop();
        auto b = pop();
        auto a = pop();
        push(tuple_of({a, b, c}));
        break;
      }
      case 'l': {
        auto n = make(Node::Type::list);
        n->items = pop_mark();
        push(n);
        break;
      }
      case 'd': {
        auto n = make(Node::Type::dict);
        set_items(n, pop_mark());
        push(n);
        break;
      }
      case 'N': push(scalar(Node::Type::none)); break;
      case 0x88:
      case 0x89: {
        auto n = make(Node::Type::boolean);
        n->b = op_ == 0x88;
        push(n);
        break;
      }
      case 'J': push(integer(static_cast<int32_t>(read_le(4)))); break;
      case 'K': push(integer(static_cast<int64_t>(read_le(1)))); break;
      case 'M': push(integer(static_cast<int64_t>(read_le(2)))); break;
      case 'I': {
        const std::string line = read_line();
        if (line == "01" || line == "00") {  // protocol 0 spells True / False this way
          auto n = make(Node::Type::boolean);
          n->b = line == "01";
          push(n);
        } else {
          push(integer(parse_decimal(line)));
        }
        break;
      }
      case 'L': push(integer(parse_decimal(read_line()))); break;
      case 0x8a: push(integer(read_long(read_le(1)))); break;
      case 0x8b: push(integer(read_long(read_le(4)))); break;
      case 'G': {
        const char* p = take(8);
        uint64_t bits = 0;
        for (int k = 0; k < 8; ++k) bits = (bits << 8) | static_cast<unsigned char>(p[k]);  // big-endian
        auto n = make(Node::Type::floating);
        std::memcpy(&n->f, &bits, 8);
        push(n);
        break;
      }
      case 'F': {
        const std::string line = read_line();
        auto n = make(Node::Type::floating);
        try {
          size_t used = 0;
          n->f = std::stod(line, &used);
          if (used != line.size()) throw std::invalid_argument("");
        } catch (const std::exception&) {
          corrupt("bad float literal '" + line + "'");
        }
        push(n);
        break;
      }
      case 'X': {
        const uint64_t n = read_le(4);
        push(text(Node::Type::string, take(n), n));
        break;
      }
      case 0x8c: {
        const uint64_t n = read_le(1);
        push(text(Node::Type::string, take(n), n));
        break;
      }
      case 0x8d: {
        const uint64_t n = read_le(8);
        push(text(Node::Type::string, take(n), n));
        break;
      }
      case 'B': {
        const uint64_t n = read_le(4);
        push(text(Node::Type::bytes, take(n), n));
        break;
      }
      case 'C': {
        const uint64_t n = read_le(1);
        push(text(Node::Type::bytes, take(n), n));
        break;
      }
      case 0x8e:
      case 0x96: {  // BINBYTES8, BYTEARRAY8 (a bytearray is bytes here)
        const uint64_t n = read_le(8);
        push(text(Node::Type::bytes, take(n), n));
        break;
      }
      case 'T': {  // Python 2 str: raw bytes, kept as a string (the encoding='latin1' reading)
        const auto n = static_cast<int32_t>(read_le(4));
        if (n < 0) corrupt("negative string length");
        push(text(Node::Type::string, take(n), n));
        break;
      }
      case 'U': {
        const uint64_t n = read_le(1);
        push(text(Node::Type::string, take(n), n));
        break;
      }
      case 0x94: memo_put(memo_.size()); break;
      case 'p': memo_put(static_cast<uint64_t>(parse_decimal(read_line()))); break;
      case 'q': memo_put(read_le(1)); break;
      case 'r': memo_put(read_le(4)); break;
      case 'g': memo_get(static_cast<uint64_t>(parse_decimal(read_line()))); break;
      case 'h': memo_get(read_le(1)); break;
      case 'j': memo_get(read_le(4)); break;
      case 'c': {
        const std::string module = read_line();
        const std::string name = read_line();
        push_global(module, name);
        break;
      }
      case 0x93: {
        auto name = pop();
        auto module = pop();
        if (module->type != Node::Type::string || name->type != Node::Type::string) {
          corrupt("STACK_GLOBAL expects two strings");
        }
        push_global(module->s, name->s);
        break;
      }
      case 'R': {
        auto args = pop();
        auto callable = pop();
        push(reduce(*callable, *args));
        break;
      }
      case 'b': {
        auto state = pop();
        build(*top(), *state);
        break;
      }
      case '0': pop(); break;
      case '1': pop_mark(); break;
      case '2': push(top()); break;
      case 'Q': {
        if (!torch_)
          fail_at(op_pos_, "persistent ids (e.g. torch.save files) are not supported; this reader takes data pickles");
        auto pid = pop();
        push(storage(*pid));
        break;
      }
      case 'P': fail_at(op_pos_, "text persistent ids (PERSID) are not supported; torch.save writes binary ones");
      case 0x82:
      case 0x83:
      case 0x84: fail_at(op_pos_, "extension registry codes are not supported");
      case 0x97:
      case 0x98: fail_at(op_pos_, "out-of-band buffers (pickle protocol 5 buffer_callback) are not supported");
      case 0x81:
      case 0x92:
      case 'i':
      case 'o':
        fail_at(op_pos_, std::string("refusing ") + opcode_name(op_) + ": pickles may not instantiate objects here");
      default: {
        char hex[8];
        std::snprintf(hex, sizeof hex, "0x%02x", op_);
        fail_at(op_pos_, std::string("corrupt pickle: unknown opcode ") + hex);
      }
    }
  }

  // ---- the value tree

  PickleValue convert(const Node& n, int depth) const {
    if (depth > 500) fail_at(op_pos_, "pickle nests deeper than 500 levels (a self-referencing object?)");
    // An object shared through the memo is copied into the tree at every use: 30 levels of one shared list are
    // 2^30 values from 250 bytes. The tree may hold at most a million values plus 64 per byte of the file.
    if (++converted_ > 1000000 + 64 * b_.size())
      fail_at(op_pos_, "pickle expands to more than " + std::to_string(1000000 + 64 * b_.size()) +
                           " values (objects shared through the memo, copied at every use)");
    PickleValue v;
    switch (n.type) {
      case Node::Type::none: break;
      case Node::Type::boolean: v.value = n.b; break;
      case Node::Type::integer: v.value = n.i; break;
      case Node::Type::floating: v.value = n.f; break;
      case Node::Type::string: v.value = n.s; break;
      case Node::Type::bytes: v.value = PickleBytes{n.s}; break;
      case Node::Type::ndarray: v.value = n.tensor; break;
      case Node::Type::strings: {
        if (n.zero_dim && n.strs.size() == 1) {
          v.value = n.strs[0];
        } else {
          PickleList l;
          for (const auto& s : n.strs) l.items.push_back(PickleValue{s});
          v.value = std::move(l);
        }
        break;
      }
      case Node::Type::list:
      case Node::Type::tuple: {
        std::vector<PickleValue> items;
        items.reserve(n.items.size());
        for (const auto& c : n.items) items.push_back(convert(*c, depth + 1));
        if (n.type == Node::Type::list) v.value = PickleList{std::move(items)};
        else v.value = PickleTuple{std::move(items)};
        break;
      }
      case Node::Type::dict: {
        PickleDict d;
        std::unordered_map<std::string, size_t> string_keys;  // a later SETITEM with the same key replaces
        for (size_t k = 0; k + 1 < n.items.size(); k += 2) {
          PickleValue key = convert(*n.items[k], depth + 1);
          PickleValue val = convert(*n.items[k + 1], depth + 1);
          if (key.kind() == PickleValue::Kind::list || key.kind() == PickleValue::Kind::dict ||
              key.kind() == PickleValue::Kind::ndarray) {
            fail_at(op_pos_, std::string("corrupt pickle: unhashable dict key of type ") + key.kind_name());
          }
          if (key.kind() == PickleValue::Kind::string) {
            const auto it = string_keys.find(std::get<std::string>(key.value));
            if (it != string_keys.end()) {
              d.items[it->second].second = std::move(val);
              continue;
            }
            string_keys[std::get<std::string>(key.value)] = d.items.size();
          }
          d.items.emplace_back(std::move(key), std::move(val));
        }
        v.value = std::move(d);
        break;
      }
      case Node::Type::global:
      case Node::Type::dtype:
      case Node::Type::pending_array:
      case Node::Type::storage:
        fail_at(op_pos_, std::string("pickle holds a bare ") + node_type_name(n.type) + ", which is not data");
    }
    return v;
  }

  const std::string& b_;
  const std::string& name_;
  const TorchStorageLoader* torch_ = nullptr;  // torch.save pickles: persistent ids name storages
  size_t pos_ = 0;
  size_t op_pos_ = 0;
  mutable size_t converted_ = 0;  // values made by convert()
  unsigned char op_ = 0;
  std::vector<NodePtr> stack_;
  std::vector<size_t> marks_;
  std::unordered_map<uint64_t, NodePtr> memo_;
  std::vector<std::weak_ptr<Node>> made_;  // every node made, for the destructor
};

[[noreturn]] void kind_error(const std::string& where, const char* expected, const PickleValue& v) {
  throw UserError(where + ": expected " + expected + ", found " + v.kind_name());
}

}  // namespace

const char* PickleValue::kind_name() const {
  static const char* names[] = {"none", "bool", "int", "float", "str", "bytes", "list", "tuple", "dict", "ndarray"};
  return names[value.index()];
}

bool PickleValue::as_bool(const std::string& where) const {
  if (kind() != Kind::boolean) kind_error(where, "a bool", *this);
  return std::get<bool>(value);
}

int64_t PickleValue::as_int(const std::string& where) const {
  if (kind() != Kind::integer) kind_error(where, "an int", *this);
  return std::get<int64_t>(value);
}

double PickleValue::as_double(const std::string& where) const {
  if (kind() == Kind::floating) return std::get<double>(value);
  if (kind() == Kind::integer) return static_cast<double>(std::get<int64_t>(value));
  if (kind() == Kind::ndarray && std::get<torch::Tensor>(value).numel() == 1) {
    return std::get<torch::Tensor>(value).to(torch::kDouble).item<double>();
  }
  kind_error(where, "a number", *this);
}

const std::string& PickleValue::as_string(const std::string& where) const {
  if (kind() != Kind::string) kind_error(where, "a str", *this);
  return std::get<std::string>(value);
}

const std::string& PickleValue::as_bytes(const std::string& where) const {
  if (kind() != Kind::bytes) kind_error(where, "bytes", *this);
  return std::get<PickleBytes>(value).data;
}

const std::vector<PickleValue>& PickleValue::as_items(const std::string& where) const {
  if (kind() == Kind::list) return std::get<PickleList>(value).items;
  if (kind() == Kind::tuple) return std::get<PickleTuple>(value).items;
  kind_error(where, "a list or tuple", *this);
}

const PickleDict& PickleValue::as_dict(const std::string& where) const {
  if (kind() != Kind::dict) kind_error(where, "a dict", *this);
  return std::get<PickleDict>(value);
}

const torch::Tensor& PickleValue::as_tensor(const std::string& where) const {
  if (kind() != Kind::ndarray) kind_error(where, "a numeric ndarray", *this);
  return std::get<torch::Tensor>(value);
}

const PickleValue* PickleValue::find(const std::string& key) const {
  if (kind() != Kind::dict) return nullptr;
  for (const auto& kv : std::get<PickleDict>(value).items) {
    if (kv.first.kind() == Kind::string && std::get<std::string>(kv.first.value) == key) return &kv.second;
  }
  return nullptr;
}

std::vector<std::string> PickleValue::keys() const {
  std::vector<std::string> out;
  if (kind() != Kind::dict) return out;
  for (const auto& kv : std::get<PickleDict>(value).items) {
    if (kv.first.kind() == Kind::string) out.push_back(std::get<std::string>(kv.first.value));
  }
  return out;
}

PickleValue parse_pickle(const std::string& bytes, const std::string& name) { return Unpickler(bytes, name).run(); }

PickleValue parse_torch_pickle(const std::string& bytes, const std::string& name, const TorchStorageLoader& load,
                               size_t start, size_t* end) {
  Unpickler u(bytes, name, &load, start);
  auto v = u.run();
  if (end) *end = u.end();
  return v;
}

PickleValue read_pickle(const std::string& path) { return parse_pickle(fs::read_file(path), path); }

const PickleValue& require(const PickleValue& root, const std::string& key, const std::string& path) {
  if (root.kind() != PickleValue::Kind::dict) {
    throw UserError(path + ": expected the pickle to hold a dict, found " + root.kind_name());
  }
  if (const PickleValue* v = root.find(key)) return *v;
  std::string present;
  for (const auto& k : root.keys()) present += (present.empty() ? "" : ", ") + k;
  throw UserError(path + ": no key '" + key +
                  "' in the pickled dict (keys present: " + (present.empty() ? "(none)" : present) + ")");
}

}  // namespace ude2::io
