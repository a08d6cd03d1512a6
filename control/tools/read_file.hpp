// Reading a whole text file for the command-line tools (URDF input).
#pragma once

#include <cstdio>
#include <fstream>
#include <sstream>
#include <string>

namespace wamctl::tools {

// The file's contents; prints a message and exits with status 2 when unreadable.
inline std::string read_file_or_exit(const char* path) {
  std::ifstream f(path);
  if (!f) {
    std::fprintf(stderr, "cannot open %s\n", path);
    std::exit(2);
  }
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

}  // namespace wamctl::tools
