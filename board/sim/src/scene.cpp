#include "scene.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace hullcap::sim {
namespace {

std::uint32_t hash2(std::int32_t x, std::int32_t y, std::uint32_t salt) {
  std::uint32_t h = static_cast<std::uint32_t>(x) * 0x8da6b343u ^ static_cast<std::uint32_t>(y) * 0xd8163841u ^
                    salt * 0xcb1ab31fu;
  h ^= h >> 16;
  h *= 0x7feb352du;
  h ^= h >> 15;
  h *= 0x846ca68bu;
  h ^= h >> 16;
  return h;
}
double unit(std::uint32_t h) { return (h >> 8) * (1.0 / 16777216.0); }
double smooth(double t) { return t * t * (3 - 2 * t); }

// A rectangle on a wall (coordinates along the wall s, height z).
bool inside(double s, double z, double s0, double s1, double z0, double z1) {
  return s >= s0 && s <= s1 && z >= z0 && z <= z1;
}

Eigen::Vector3d floor_albedo(double x, double y) {
  const double tile = 0.6;
  const double fx = x / tile, fy = y / tile;
  const int ix = static_cast<int>(std::floor(fx)), iy = static_cast<int>(std::floor(fy));
  const double gx = (fx - ix) * tile, gy = (fy - iy) * tile;
  const double edge = std::min(std::min(gx, tile - gx), std::min(gy, tile - gy));
  // Taped border of the 4 x 4 m active area: a sharp, bright line.
  const double tape_half = 0.025;
  const bool in_square = std::abs(x) <= 2.0 + tape_half && std::abs(y) <= 2.0 + tape_half;
  if (in_square && (std::abs(std::abs(x) - 2.0) < tape_half || std::abs(std::abs(y) - 2.0) < tape_half))
    return Eigen::Vector3d(222, 220, 205);
  if (edge < 0.006) return Eigen::Vector3d(112, 106, 98);  // grout
  const std::uint32_t th = hash2(ix, iy, 11);
  const double tint = 0.92 + 0.16 * unit(th);
  const double warm = (unit(th * 2654435761u) - 0.5) * 0.08;
  Eigen::Vector3d base(158 * (1 + warm), 142, 120 * (1 - warm));
  const double mottle = 0.86 + 0.28 * fbm(x * 2.5, y * 2.5, 4, 21);
  const double grain = 1.0 + 0.10 * (value_noise(x * 45, y * 45, 31) - 0.5);
  return base * tint * mottle * grain;
}

Eigen::Vector3d wall_albedo(int wall, double s, double z) {
  static const Eigen::Vector3d kPlaster[4] = {
      {196, 188, 170}, {168, 180, 194}, {186, 174, 162}, {172, 186, 168}};
  if (z < 0.12) return Eigen::Vector3d(86, 62, 46) * (0.9 + 0.2 * value_noise(s * 30, z * 5, 41));  // skirting
  // A door on wall 1, posters on every wall: sharp edges and strong colours.
  if (wall == 1 && inside(s, z, 2.4, 3.4, 0.0, 2.1)) {
    const double grain = 0.85 + 0.3 * value_noise(s * 4, z * 60, 43);
    return Eigen::Vector3d(122, 86, 56) * grain;
  }
  static const Eigen::Vector3d kPoster[6] = {{200, 60, 50}, {50, 90, 170}, {230, 190, 60},
                                             {60, 140, 80}, {140, 60, 140}, {40, 40, 45}};
  for (int k = 0; k < 2; ++k) {
    const double s0 = -3.6 + 3.8 * k + 0.7 * wall;
    if (inside(s, z, s0, s0 + 1.1, 1.15, 1.95)) {
      const Eigen::Vector3d& c0 = kPoster[(wall * 2 + k) % 6];
      const Eigen::Vector3d& c1 = kPoster[(wall * 2 + k + 3) % 6];
      // Bands and a circle, so the poster has inner edges too.
      const double u = (s - s0) / 1.1, v = (z - 1.15) / 0.8;
      const bool band = std::fmod(v * 5, 1.0) < 0.35;
      const bool disc = (u - 0.5) * (u - 0.5) + (v - 0.6) * (v - 0.6) * 0.5 < 0.05;
      return disc ? Eigen::Vector3d(240, 236, 228) : (band ? c1 : c0);
    }
  }
  const double variation = 0.90 + 0.20 * fbm(s * 0.7 + wall * 17, z * 0.7, 4, 51);
  const double grain = 1.0 + 0.06 * (value_noise(s * 35, z * 35, 61) - 0.5);
  Eigen::Vector3d c = kPlaster[wall] * variation * grain;
  if (std::abs(z - 1.0) < 0.03) c *= 0.8;  // chair rail
  return c;
}

Eigen::Vector3d ceiling_albedo(double x, double y) {
  const double mottle = 0.92 + 0.16 * fbm(x, y, 3, 71);
  return Eigen::Vector3d(214, 214, 208) * mottle;
}

bool ceiling_lamp(double x, double y) {
  const double px = std::fmod(std::abs(x) + 1.0, 2.5), py = std::fmod(std::abs(y) + 1.0, 2.5);
  return px > 0.9 && px < 1.6 && py > 1.0 && py < 1.5;
}

}  // namespace

double value_noise(double x, double y, std::uint32_t salt) {
  const double fx = std::floor(x), fy = std::floor(y);
  const int ix = static_cast<int>(fx), iy = static_cast<int>(fy);
  const double tx = smooth(x - fx), ty = smooth(y - fy);
  const double a = unit(hash2(ix, iy, salt)), b = unit(hash2(ix + 1, iy, salt));
  const double c = unit(hash2(ix, iy + 1, salt)), d = unit(hash2(ix + 1, iy + 1, salt));
  return (a + (b - a) * tx) * (1 - ty) + (c + (d - c) * tx) * ty;
}

double fbm(double x, double y, int octaves, std::uint32_t salt) {
  double sum = 0, weight = 0.5, total = 0;
  for (int o = 0; o < octaves; ++o) {
    sum += weight * value_noise(x, y, salt + 97u * o);
    total += weight;
    x *= 2.03;
    y *= 2.03;
    weight *= 0.5;
  }
  return sum / total;
}

RoomHit Room::intersect(const Eigen::Vector3d& o, const Eigen::Vector3d& d) const {
  RoomHit best;
  best.t = std::numeric_limits<double>::infinity();
  auto consider = [&](double t, Surface s, const Eigen::Vector3d& n) {
    if (t > 1e-9 && t < best.t) {
      best.t = t;
      best.surface = s;
      best.normal = n;
    }
  };
  if (d.z() < 0) consider(-o.z() / d.z(), Surface::kFloor, {0, 0, 1});
  if (d.z() > 0) consider((height - o.z()) / d.z(), Surface::kCeiling, {0, 0, -1});
  if (d.x() > 0) consider((half_size - o.x()) / d.x(), Surface::kWall, {-1, 0, 0});
  if (d.x() < 0) consider((-half_size - o.x()) / d.x(), Surface::kWall, {1, 0, 0});
  if (d.y() > 0) consider((half_size - o.y()) / d.y(), Surface::kWall, {0, -1, 0});
  if (d.y() < 0) consider((-half_size - o.y()) / d.y(), Surface::kWall, {0, 1, 0});
  if (best.surface != Surface::kNone) best.p_world = o + best.t * d;
  return best;
}

Eigen::Vector3d Room::albedo(const RoomHit& hit) const {
  const Eigen::Vector3d& p = hit.p_world;
  switch (hit.surface) {
    case Surface::kFloor: return floor_albedo(p.x(), p.y());
    case Surface::kCeiling: return ceiling_albedo(p.x(), p.y());
    case Surface::kWall: {
      // Wall index and the coordinate along it (left to right seen from inside).
      int wall;
      double s;
      if (hit.normal.x() < -0.5) { wall = 0; s = p.y(); }
      else if (hit.normal.x() > 0.5) { wall = 2; s = -p.y(); }
      else if (hit.normal.y() < -0.5) { wall = 1; s = -p.x(); }
      else { wall = 3; s = p.x(); }
      return wall_albedo(wall, s, p.z());
    }
    case Surface::kNone: break;
  }
  return Eigen::Vector3d::Zero();
}

Eigen::Vector3d Room::shade(const RoomHit& hit) const {
  if (hit.surface == Surface::kCeiling && ceiling_lamp(hit.p_world.x(), hit.p_world.y()))
    return Eigen::Vector3d(252, 250, 242);
  // Light normalized so that the lit floor reflects its albedo unchanged:
  // E = ambient + (1 - ambient) * (n.L) / (floor n.L). A floor point in the
  // key light's shadow keeps only `ambient`.
  const double key = (1.0 - ambient) / std::max(1e-6, to_light.z());
  double e = ambient + key * std::max(0.0, hit.normal.dot(to_light));
  if (hit.surface == Surface::kCeiling) e = ambient * 0.95;
  return albedo(hit) * e;
}

}  // namespace hullcap::sim
