// The page's files (view/web/ and three.js), embedded in the library at build time.
#pragma once

#include <string_view>

namespace pmp::view {

struct Asset {
  std::string_view name;   ///< URL path below "/", e.g. "app.js"
  std::string_view bytes;  ///< the file's contents
};

/// The embedded file called `name`, or nullptr.
const Asset* find_asset(std::string_view name);

}  // namespace pmp::view
