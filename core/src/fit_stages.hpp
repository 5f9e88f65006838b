#pragma once
// Private to the fitting code: the stages of fit.cpp that the automatic
// initialisation and the tracker (fit_tracking.cpp) are built from.

#include <Eigen/Core>
#include <array>
#include <span>

#include "hullcap/core/body_model.hpp"
#include "hullcap/core/fit.hpp"

namespace hullcap::fit {

struct FitWorkspace;

namespace stages {

// True for a DOF that wraps around (a full-turn angle: the heading).
bool wraps(int k);
// The model-term hull grid for this frame's voxels (no-op when the term is off).
void build_hull(FitWorkspace& ws, std::span<const Eigen::Vector3f> voxels);
// Priors of the next fits: axial always, temporal towards *temporal_target when given.
void set_priors(FitWorkspace& ws, const body::Pose* temporal_target);
double prior_cost(const FitWorkspace& ws, const body::Pose& q);
// D at a pose (voxels re-assigned; silhouette rays when active).
double evaluate_cost(FitWorkspace& ws, PoseFitter::Stage stage, std::span<const Eigen::Vector3f> voxels,
                     const body::Pose& pose);
// Projected Levenberg-Marquardt from q (in place); returns iterations run.
int run_lm(FitWorkspace& ws, PoseFitter::Stage stage, std::span<const Eigen::Vector3f> voxels, body::Pose& q,
           int iterations, const std::array<bool, body::kDofs>* mask);

}  // namespace stages
}  // namespace hullcap::fit
