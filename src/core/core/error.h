// One error type for the whole tool: "WHERE: REASON", where WHERE names the file, option or scene
// at fault. Thrown inside, caught once at the CLI edge and printed as a single line.
#pragma once

#include <stdexcept>
#include <string>

namespace shiftstack {

class Error : public std::runtime_error {
 public:
  Error(const std::string& where, const std::string& reason)
      : std::runtime_error(where.empty() ? reason : where + ": " + reason) {}
  explicit Error(const std::string& message) : std::runtime_error(message) {}
};

// Thrown when the user interrupted the work (SIGINT/SIGTERM); state on disk is resumable.
class Interrupted : public std::runtime_error {
 public:
  explicit Interrupted(int signal) : std::runtime_error("interrupted"), signal_(signal) {}
  int signal() const { return signal_; }

 private:
  int signal_;
};

}  // namespace shiftstack
