#include "ground_node_localization/tf_router.h"

#include <stdexcept>

namespace ground_node_localization {

TfRouter::TfRouter(const std::vector<std::string>& workers) : workers_(workers) {
  if (workers_.empty()) throw std::invalid_argument("the list of workers is empty");
  for (std::size_t i = 0; i < workers_.size(); ++i) {
    const std::string& w = workers_[i];
    if (w.empty()) throw std::invalid_argument("a worker name is empty");
    if (w.find('/') != std::string::npos)
      throw std::invalid_argument("worker '" + w + "' holds a '/': give the frame prefix alone (worker_07)");
    if (!index_by_prefix_.emplace(w, static_cast<int>(i)).second)
      throw std::invalid_argument("worker '" + w + "' is listed twice");
  }
}

int TfRouter::route(const std::string& child_frame_id) const {
  const std::size_t begin = !child_frame_id.empty() && child_frame_id[0] == '/' ? 1 : 0;
  const std::size_t slash = child_frame_id.find('/', begin);
  if (slash == std::string::npos) return -1;  // an unprefixed frame: shared or nobody's
  const auto it = index_by_prefix_.find(child_frame_id.substr(begin, slash - begin));
  return it == index_by_prefix_.end() ? -1 : it->second;
}

}  // namespace ground_node_localization
