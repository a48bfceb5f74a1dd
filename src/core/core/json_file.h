// Reading a JSON file with one-line errors naming it: shared by the scene-file loader (render) and
// the passes.json / run.json readers (stream).
#pragma once

#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "core/error.h"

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

}  // namespace shiftstack
