// A restricted unpickler for data pickles (AIST++ motion files): protocols 2-5 (and the simple text
// opcodes of 0/1), producing a plain value tree. numpy arrays pickled with pickle.dump become tensors.
//
// Nothing in a pickle is ever executed. The only globals accepted are the numpy array machinery
// (numpy.core.multiarray._reconstruct / scalar, numpy._core.multiarray.* under numpy 2, numpy.ndarray,
// numpy.dtype) and _codecs.encode (protocol 2's spelling of a bytes object), each interpreted by this
// reader, not called. Any other global (os.system, builtins.eval, ...) is a UserError naming the file and
// the global, raised when the GLOBAL opcode is read, before any argument is built. Persistent ids,
// extension codes, out-of-band buffers and object instantiation (NEWOBJ, INST, OBJ) are refused too.
//
// numpy arrays: numeric dtypes map to torch as in io/npy.h (contiguous, C order); text arrays
// ('U'/'S') become a list of strings (a string for a 0-d array); object arrays are refused.
// numpy scalars (np.float64(1.5)) become 0-d tensors. Sets become lists.
#pragma once

#include <torch/types.h>

#include <cstdint>
#include <functional>
#include <string>
#include <utility>
#include <variant>
#include <vector>

namespace ude2::io {

struct PickleValue;

struct PickleBytes {
  std::string data;
};
struct PickleList {
  std::vector<PickleValue> items;
};
struct PickleTuple {
  std::vector<PickleValue> items;
};
// Insertion order, as in Python; keys are unique (a repeated key replaces the earlier value).
struct PickleDict {
  std::vector<std::pair<PickleValue, PickleValue>> items;
};

struct PickleValue {
  enum class Kind { none, boolean, integer, floating, string, bytes, list, tuple, dict, ndarray };
  std::variant<std::monostate, bool, int64_t, double, std::string, PickleBytes, PickleList, PickleTuple, PickleDict,
               torch::Tensor>
      value;

  Kind kind() const { return static_cast<Kind>(value.index()); }
  // "none", "bool", "int", "float", "str", "bytes", "list", "tuple", "dict", "ndarray"
  const char* kind_name() const;

  // Typed access; `where` prefixes the UserError on a kind mismatch ("PATH: smpl_poses").
  bool as_bool(const std::string& where = "pickle") const;
  int64_t as_int(const std::string& where = "pickle") const;
  // An int, a float, or a one-element ndarray (numpy scalars are 0-d arrays).
  double as_double(const std::string& where = "pickle") const;
  const std::string& as_string(const std::string& where = "pickle") const;
  const std::string& as_bytes(const std::string& where = "pickle") const;
  // The items of a list or a tuple.
  const std::vector<PickleValue>& as_items(const std::string& where = "pickle") const;
  const PickleDict& as_dict(const std::string& where = "pickle") const;
  const torch::Tensor& as_tensor(const std::string& where = "pickle") const;

  // Dict lookup by string key; nullptr when this is not a dict or the key is absent.
  const PickleValue* find(const std::string& key) const;
  // String keys of a dict, in order (other keys are left out).
  std::vector<std::string> keys() const;
};

// Read and decode `path`; errors name the file and, for corrupt data, the byte offset.
PickleValue read_pickle(const std::string& path);
// Decode pickle bytes; `name` (the file path) starts every error message.
PickleValue parse_pickle(const std::string& bytes, const std::string& name);

// torch.save pickles (io/torch_file.h reads the files): the same reader with the tensor rebuilders
// (torch._utils._rebuild_tensor_v2, _rebuild_parameter), collections.OrderedDict and torch.<T>Storage types allowed,
// and binary persistent ids ('storage', torch.<T>Storage, key, location, numel) resolved by `load`, which returns
// the storage's flat elements [numel] of that type. Tensors become contiguous copies of their views (bounds
// checked); a state dict's attributes (_metadata) are dropped. The pickle starts at byte `start` of `bytes`, and
// `end` (when given) receives the byte after its STOP.
using TorchStorageLoader = std::function<torch::Tensor(const std::string& key, torch::ScalarType type, int64_t numel)>;
PickleValue parse_torch_pickle(const std::string& bytes, const std::string& name, const TorchStorageLoader& load,
                               size_t start = 0, size_t* end = nullptr);

// The entry `key` of the dict `root` read from `path`; UserError naming the file, the key and the keys present.
const PickleValue& require(const PickleValue& root, const std::string& key, const std::string& path);

}  // namespace ude2::io

namespace ude2::io {

// A pickle (protocol 3, what numpy's np.save writes inside an object .npy) of plain data: None, bool, int,
// float, str, bytes, list, tuple, dict and ndarrays (torch tensors of bool, int32, int64, float32 or float64,
// written as numpy arrays: numpy.core.multiarray._reconstruct and the array's state, C order). UserError for
// another tensor type.
std::string encode_pickle(const PickleValue& value);

// The .npy np.save writes for a Python object such as a dict (demo.py's outputs): a 0-d array of dtype object
// whose element is `value`; np.load(path, allow_pickle=True).item() gives it back. Written atomically.
void write_npy_object(const std::string& path, const PickleValue& value);

}  // namespace ude2::io
