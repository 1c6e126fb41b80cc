#include "core/error.h"

namespace ude2 {

std::string file_error(const std::string& path, const std::string& what) { return path + ": " + what; }

std::string quote(const std::string& s) { return "'" + s + "'"; }

}  // namespace ude2
