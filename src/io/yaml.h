// YAML files (the official UDE-2 configs: configs/ude/config_exp1.yaml, configs/vqvae/*/config_vqvae.yaml) read
// through yaml-cpp into the JSON value every config of ude2 is, so the typed readers of core/config.h apply to
// them. Plain scalars take YAML 1.2's core schema (null, ~ and empty; true/false; integers, decimal, 0x and 0o;
// floats, .inf and .nan); quoted scalars stay strings. Anchors and aliases resolve; mapping keys must be scalars; a
// repeated key keeps its last value, as PyYAML does (with a warning naming the line).
#pragma once

#include <string>

#include "core/config.h"

namespace ude2::io {

// The YAML document of `path` as JSON. UserError naming the file, line and column on a syntax error, and the
// file on a missing or unreadable file, more than one document, or a mapping key that is not a scalar.
Json read_yaml_file(const std::string& path);
// The same for text in memory; `name` is what messages call it.
Json parse_yaml(const std::string& text, const std::string& name);

}  // namespace ude2::io
