// Reading a JSON file with one-line errors naming it, and warning about the keys it does not know:
// shared by the scene-file loader (render) and the passes.json / run.json readers (stream).
#pragma once

#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <string>

#include "core/error.h"
#include "core/progress.h"

namespace shiftstack {

inline nlohmann::json read_json_file(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw Error(path, "cannot open");
  try {
    return nlohmann::json::parse(f);
  } catch (const std::exception& e) {
    std::string why = e.what();
    throw Error(path, "malformed JSON: " + why.substr(0, why.find('\n')));
  }
}

// A key of object `o` that is not in `known` (a typo: "positon", "shfit") is a warning on the
// log naming `where` it is; the reader goes on without it.
inline void warn_unknown_keys(const nlohmann::json& o, const std::set<std::string>& known,
                              const std::string& where) {
  for (auto it = o.begin(); it != o.end(); ++it)
    if (!known.count(it.key()))
      log_line("warning: " + where + ": unknown key \"" + it.key() + "\" (ignored)");
}

}  // namespace shiftstack
