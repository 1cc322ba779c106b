// No exception may leave a callback: roscpp does not catch it, the nodelet manager dies, and with a
// `required` launch everything else does. Every callback of the package runs its body through
// guarded(), which reports what was thrown (throttled log, a diagnostics entry) and carries on.
#pragma once

#include <ros/console.h>

#include <exception>
#include <string>

#include "stage_diagnostics.h"

namespace ground_node_localization {

/// Runs `body()`. Anything it throws is logged (at most every 5 s per call site), counted in
/// `diagnostics` as refused input "exception_in_<where>" and swallowed. False when it threw.
template <class Body>
bool guarded(const std::string& nodelet_name, const char* where, StageDiagnostics* diagnostics, Body&& body) noexcept {
  std::string what;
  try {
    body();
    return true;
  } catch (const std::exception& e) {
    what = e.what();
  } catch (...) {
    what = "unknown exception";
  }
  try {
    const std::string message = nodelet_name + ": " + where + " refused its input (" + what +
                                "); the pipeline goes on. Please report this with the input that caused it.";
    ROS_ERROR_STREAM_THROTTLE(5.0, message);
    if (diagnostics) diagnostics->refuse(std::string("exception_in_") + where, message);
  } catch (...) {
    // Out of memory while reporting: nothing more can be done, and nothing may escape.
  }
  return false;
}

/// A dynamic_reconfigure callback's body: `accept()` takes the new values (true) or refuses them
/// (false, after logging why). A refused or throwing one puts `*accepted_config` back into `config`,
/// which dynamic_reconfigure then stores and advertises, so the server never shows values not in force.
template <class Config, class Accept>
void acceptOrRestore(const std::string& nodelet_name, StageDiagnostics* diagnostics, Config& config,
                     Config* accepted_config, Accept&& accept) noexcept {
  bool accepted = false;
  guarded(nodelet_name, "reconfigure", diagnostics, [&]() { accepted = accept(); });
  if (accepted) {
    *accepted_config = config;
    return;
  }
  if (diagnostics)
    diagnostics->refuse("reconfigure_refused",
                        "a reconfigure was refused (see the log); the last accepted configuration stays in force");
  config = *accepted_config;
}

}  // namespace ground_node_localization
