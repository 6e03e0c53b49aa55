// TorchScript modules serialised into memory (see module.h for why).

#include <torch/csrc/jit/api/module.h>

#include <cstdlib>
#include <cstring>
#include <sstream>
#include <string>

#include "guard.h"
#include "module.h"

extern "C" int rmm_module_bytes(const void *module, uint8_t **bytes, size_t *len) {
  return rm::guarded(-1, [&] {
    std::ostringstream out;
    static_cast<const torch::jit::Module *>(module)->save(out);
    const std::string data = out.str();
    auto *copy = static_cast<uint8_t *>(std::malloc(data.size() == 0 ? 1 : data.size()));
    if (copy == nullptr) {
      throw std::bad_alloc();
    }
    std::memcpy(copy, data.data(), data.size());
    *bytes = copy;
    *len = data.size();
    return 0;
  });
}

extern "C" void rmm_free(uint8_t *bytes) { std::free(bytes); }

extern "C" const char *rmm_last_error(void) { return rm::last_error().c_str(); }
