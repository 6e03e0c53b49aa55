// A TorchScript module's serialised bytes, for `src/commands/export.rs`. tch saves a
// module only to a path, through a writer that throws from its destructor when a write
// failed (a full disk): an exception no try can catch, which ends the process in
// std::terminate. Serialising into memory cannot fail that way; Rust then writes the
// bytes and reports a failed write as an error. No call lets a C++ exception out.
#pragma once

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

// The bytes `module` (a torch::jit::Module, tch's CModule handle) saves to, in a new
// malloc'd buffer in *bytes (free it with rmm_free) of *len bytes: 0, or -1 with the
// reason in rmm_last_error.
int rmm_module_bytes(const void *module, uint8_t **bytes, size_t *len);
void rmm_free(uint8_t *bytes);
const char *rmm_last_error(void);

#ifdef __cplusplus
}
#endif
