// PyTorch files (torch.save: the released UDE-2 checkpoints, any state dict) read without Python and without
// running any of the pickle: the zip format (torch >= 1.6: ARCHIVE/data.pkl, ARCHIVE/data/KEY, ARCHIVE/byteorder)
// and the legacy one (torch < 1.6 or _use_new_zipfile_serialization=False: the magic number, protocol and system
// pickles, the data pickle, the list of storage keys, then each storage as an int64 count and its bytes). The
// data pickle goes through the restricted unpickler of io/pickle.h in its torch mode: tensors (views of their
// storages, bounds checked, copied contiguous), parameters, OrderedDicts (a state dict's _metadata dropped) and
// plain data; any other global is refused before anything is built. Little-endian storages only.
#pragma once

#include <map>
#include <string>

#include <torch/types.h>

#include "io/pickle.h"

namespace ude2::io {

// The object torch.save wrote. UserError naming the file for anything that is not one of the two formats, a
// truncated storage, a storage the pickle names that is absent, or a refused global.
PickleValue read_torch_file(const std::string& path);

// The tensors of a (nested) state dict, by their dotted names: the dict at `key` of the file's object ("" = the
// object itself; "model" for {"model": state_dict, "epoch": ...}), nested dicts joined with '.'. Non-tensor
// entries are left out. UserError naming the file and the key when it is absent or not a dict.
std::map<std::string, torch::Tensor> read_state_dict(const std::string& path, const std::string& key = "");
// The same for an object read_torch_file returned (one read for several dicts of one file); `path` names it.
std::map<std::string, torch::Tensor> state_dict_of(const PickleValue& object, const std::string& key,
                                                   const std::string& path);

}  // namespace ude2::io
