// The semantic prior of the generator kind (paper Eq. 4): e_m from a frozen evaluator checkpoint, normally the
// motion autoencoder (its mu). Registered during static initialisation, like the model kinds, so train_task.cpp
// needs no evaluator header and a build without the evaluators simply has no prior to load.
#include <memory>

#include <torch/torch.h>

#include "eval/evaluators.h"
#include "generator/train_task.h"

namespace ude2::generator {
namespace {

MotionPriorHandle load_evaluator_prior(const std::string& path) {
  auto prior = std::make_shared<eval::MotionPrior>(eval::MotionPrior::load(path));
  MotionPriorHandle h;
  h.dim = prior->dim();
  h.embed = [prior](const std::vector<MotionClip>& clips) {
    torch::NoGradGuard no_grad;
    return prior->embed_motion(clips);
  };
  return h;
}

[[maybe_unused]] const bool kRegistered = [] {
  register_motion_prior_loader(load_evaluator_prior);
  return true;
}();

}  // namespace
}  // namespace ude2::generator
