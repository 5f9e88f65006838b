#pragma once
// The studio's static room (private to board/sim): a box of floor, four walls
// and a ceiling around the rig, with procedural textures (tiles, plaster,
// posters, a door, taped active-area border), lit by one directional key
// light plus ambient light.

#include <Eigen/Core>
#include <cstdint>

namespace hullcap::sim {

enum class Surface : std::uint8_t { kNone, kFloor, kWall, kCeiling };

struct RoomHit {
  Surface surface = Surface::kNone;
  Eigen::Vector3d p_world = Eigen::Vector3d::Zero();
  Eigen::Vector3d normal = Eigen::Vector3d::Zero();  // towards the room's inside
  double t = 0;                                     // distance along the ray
};

struct Room {
  double half_size = 6.5;
  double height = 3.6;
  Eigen::Vector3d to_light = Eigen::Vector3d(0, 0, 1);  // unit
  double ambient = 0.7;

  // First surface the ray (origin inside the room) meets.
  RoomHit intersect(const Eigen::Vector3d& origin, const Eigen::Vector3d& direction) const;
  // Reflected colour (RGB, 0..255) at a hit: albedo texture times light.
  Eigen::Vector3d shade(const RoomHit& hit) const;
  // Albedo (RGB, 0..255) of the surface at a hit.
  Eigen::Vector3d albedo(const RoomHit& hit) const;
};

// Smooth value noise in [0, 1] and its fractal sum (for textures).
double value_noise(double x, double y, std::uint32_t salt);
double fbm(double x, double y, int octaves, std::uint32_t salt);

}  // namespace hullcap::sim
