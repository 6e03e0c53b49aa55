// One guard for every `extern "C"` entry point of the shims: a C++ exception must never
// unwind into Rust (undefined behaviour, in practice an abort). `guarded` runs the body,
// catches everything, and leaves the reason in a thread-local message that each shim
// hands out through its `*_last_error` function.
#pragma once

#include <exception>
#include <string>
#include <utility>

#if __has_include(<c10/util/Exception.h>)
#include <c10/util/Exception.h>
#define RM_GUARD_WITH_C10 1
#endif

namespace rm {

// The reason of the last failed call on this thread, shared by every shim.
inline std::string &last_error() {
  static thread_local std::string message;
  return message;
}

// `body()`, or `on_error` with the reason in last_error() when it throws anything.
template <typename R, typename F>
R guarded(R on_error, F &&body) noexcept {
  try {
    return std::forward<F>(body)();
  }
#ifdef RM_GUARD_WITH_C10
  catch (const c10::Error &e) {
    // libtorch's message without its C++ stack trace.
    last_error() = e.what_without_backtrace();
  }
#endif
  catch (const std::exception &e) {
    last_error() = e.what();
  } catch (...) {
    last_error() = "unknown C++ exception";
  }
  return on_error;
}

}  // namespace rm
