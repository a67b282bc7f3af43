// Errors carry the exit status of the contract: 2 bad input, 3 numerical instability, 4 I/O failure.
// They are thrown where the problem is seen and turned into one message and one exit status on every rank by
// comm/collective.hpp (comm::agree), so no rank hangs in a collective another rank never reaches.
#pragma once
#include <stdexcept>
#include <string>

namespace granular {

enum ExitCode : int { kExitOk = 0, kExitInput = 2, kExitUnstable = 3, kExitIO = 4 };

struct Error : std::runtime_error {
  int code;
  Error(int c, const std::string& what) : std::runtime_error(what), code(c) {}
};
struct InputError : Error {
  explicit InputError(const std::string& w) : Error(kExitInput, w) {}
};
struct UnstableError : Error {
  explicit UnstableError(const std::string& w) : Error(kExitUnstable, w) {}
};
struct IOError : Error {
  explicit IOError(const std::string& w) : Error(kExitIO, w) {}
};

}  // namespace granular
