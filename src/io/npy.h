// NumPy .npy / .npz files: the array format of HumanML3D (new_joint_vecs, Mean/Std) and AMASS (npz).
//
// Reading accepts format versions 1.0, 2.0 and 3.0, C and Fortran order, little/big/no-endian
// descriptors ('<', '>', '|', '='), and these dtypes, mapped to torch:
//   b1 -> kBool    i1 -> kInt8   i2 -> kInt16  i4 -> kInt32  i8 -> kInt64
//   u1 -> kUInt8   u2 -> kInt32  u4 -> kInt64  u8 -> kInt64 (torch has no uint16/32/64: each widens to
//                                               the next signed type; u8 values above INT64_MAX are refused)
//   f2 -> kHalf    f4 -> kFloat  f8 -> kDouble
// The result is always a contiguous C-order CPU tensor in native byte order.
// Text arrays (numpy 'U' unicode = UTF-32 code units, 'S' bytes) are read as strings (UTF-8), flattened in
// C order. Object arrays ('|O') are pickled Python objects and are refused, as are structured dtypes.
// Writing produces version 1.0 (2.0 when the header needs it), little-endian, C order.
#pragma once

#include <torch/types.h>

#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <vector>

namespace ude2::io {

// One parsed dtype descriptor ("<f4", "|b1", ">U6", ...).
struct NpyDtype {
  char byte_order = '|';  // '<' little, '>' big, '|' not applicable (single bytes, text 'S')
  char kind = 'f';        // b, i, u, f, U (unicode), S (bytes)
  int64_t item_size = 4;  // bytes per element (for 'U': 4 per character)
  bool is_text() const { return kind == 'U' || kind == 'S'; }
};

// Parse an array-protocol dtype string ("<f4", ">i8", "|b1", "=f8", and the order-less "f8" / "U6" that
// pickled dtypes use, meaning native order); `where` prefixes the UserError ("PATH" or "PATH: entry").
NpyDtype parse_npy_dtype(const std::string& descr, const std::string& where);

// The torch type an array of `dtype` becomes (the table above). Text dtypes have none (UserError).
torch::ScalarType npy_torch_type(const NpyDtype& dtype, const std::string& where);

// Raw array bytes (as stored in .npy data or a pickled ndarray) -> contiguous C-order tensor.
// `data` must hold at least prod(shape) * item_size bytes; extra bytes are an error too (corrupt file).
torch::Tensor npy_bytes_to_tensor(const char* data, size_t size, const NpyDtype& dtype,
                                  const std::vector<int64_t>& shape, bool fortran_order, const std::string& where);

// Raw text array bytes -> strings (trailing NULs stripped, UTF-8), flattened in C order.
std::vector<std::string> npy_bytes_to_strings(const char* data, size_t size, const NpyDtype& dtype,
                                              const std::vector<int64_t>& shape, bool fortran_order,
                                              const std::string& where);

// An array that is either numeric (`tensor` defined) or text (`strings`, flattened in C order).
struct NpyArray {
  std::string descr;                 // the dtype as written in the header ("<f4", "<U6")
  std::vector<int64_t> shape;        // as in the file; {} for a 0-d array
  torch::Tensor tensor;              // numeric arrays: contiguous, C order, shape == `shape`
  std::vector<std::string> strings;  // text arrays: prod(shape) strings (1 for a 0-d array)
  bool is_text() const { return !tensor.defined(); }
};

// Decode .npy bytes held in memory; `where` names them in errors ("PATH" or "PATH: poses.npy").
NpyArray decode_npy(const std::string& bytes, const std::string& where);
// Encode a tensor as .npy bytes (little-endian, C order). kBFloat16 is widened to f4; complex is refused.
std::string encode_npy(const torch::Tensor& tensor);
// Encode UTF-8 text as a 0-d unicode array ('<U' + its length in code points, UTF-32), as numpy saves a Python
// str (np.savez(f, gender='neutral')); UserError naming `where` for bytes that are not UTF-8.
std::string encode_npy_text(const std::string& utf8, const std::string& where);

// Read a numeric .npy file; a text array is a UserError (use read_npy_array).
// The header of a 0-d object array's .npy (np.save of a dict; its pickle follows, io::write_npy_object).
std::string npy_object_header();

torch::Tensor read_npy(const std::string& path);
// Read any supported .npy file (numeric or text).
NpyArray read_npy_array(const std::string& path);
// Write `tensor` atomically (temporary name + rename).
void write_npy(const std::string& path, const torch::Tensor& tensor);

// .npz (a zip of .npy files, stored or deflated). Keys are entry names without the ".npy" suffix.
// read_npz returns the numeric entries only: text entries (AMASS 'gender', 'labels') are left out of it;
// read_npz_strings returns just those, and read_npz_arrays returns everything.
std::map<std::string, torch::Tensor> read_npz(const std::string& path);
std::map<std::string, std::vector<std::string>> read_npz_strings(const std::string& path);
std::map<std::string, NpyArray> read_npz_arrays(const std::string& path);

// The entries of a zip archive whose names `wanted` accepts, name -> bytes, each read whole (its CRC checked,
// sizes bounded as for .npz). UserError naming the file ("PATH: not a readable KIND (zip) archive: ...") or the
// entry. torch.save files are zip archives too (io/torch_file.h).
std::map<std::string, std::string> read_zip_entries(const std::string& path, const std::string& kind,
                                                    const std::function<bool(const std::string&)>& wanted);

// What an .npy header says, without the data.
struct NpyHeader {
  std::string descr;           // the dtype as written
  std::vector<int64_t> shape;  // as in the file
  bool fortran_order = false;
  bool text = false;                 // a unicode / bytes array
  uint64_t data_offset = 0;          // where the data starts in the .npy bytes
  uint64_t bytes = 0;                // read_npz_headers: the entry's uncompressed size
  std::vector<std::string> strings;  // read_npz_headers: a text entry's strings, when it is small enough
};
// The header of .npy bytes (at least the header itself; the data may be absent). UserError naming `where`.
NpyHeader decode_npy_header(const std::string& bytes, const std::string& where);
// Every entry's header of an .npz in one pass, reading no numeric data (ude2-data info): a 1 MB archive that
// inflates to 1 GB costs its headers only. Text entries of at most `text_bytes` are decoded into `strings`.
std::map<std::string, NpyHeader> read_npz_headers(const std::string& path, uint64_t text_bytes = 0);

// Write numeric arrays as a deflated .npz, atomically (temporary name + rename). Keys get ".npy" appended.
// Entries carry a fixed time (1980-01-01), so the same arrays give the same bytes. `texts` are written as 0-d
// unicode arrays (encode_npy_text); a key in both maps is an error.
void write_npz(const std::string& path, const std::map<std::string, torch::Tensor>& arrays,
               const std::map<std::string, std::string>& texts = {});

// The entry `key` of an npz read from `path`; UserError naming the file, the key and the keys present.
const torch::Tensor& require(const std::map<std::string, torch::Tensor>& arrays, const std::string& key,
                             const std::string& path);
const NpyArray& require(const std::map<std::string, NpyArray>& arrays, const std::string& key, const std::string& path);

}  // namespace ude2::io
