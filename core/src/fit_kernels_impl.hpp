// The bodies of the vectorised fitting kernels (fit_kernels.hpp), written
// once on a small lane type V (load, set1, fma, sqrt, lt, select, ...) and
// included by fit_kernels.cpp once per instruction set, inside that set's
// `#pragma GCC target` region and namespace. No include guard: on purpose.

// The OBE distance (and, with `grad`, its gradient in the segment's frame
// before the R^T of the caller) of the points (cx, cy, cz).
inline V obe_distance(const VoxelSegment& g, V cx, V cy, V cz, M& degenerate) {
  const V px = fma(set1(g.r[0]), cx, fma(set1(g.r[1]), cy, fma(set1(g.r[2]), cz, set1(g.o[0]))));
  const V py = fma(set1(g.r[3]), cx, fma(set1(g.r[4]), cy, fma(set1(g.r[5]), cz, set1(g.o[1]))));
  const V pz = fma(set1(g.r[6]), cx, fma(set1(g.r[7]), cy, fma(set1(g.r[8]), cz, set1(g.o[2]))));
  const V ia0 = set1(g.inv_a[0]), ia1 = set1(g.inv_a[1]), ia2 = set1(g.inv_a[2]);
  const V ux = px * ia0, uy = py * ia1, uz = pz * ia2;
  const V r2 = fma(ux, ux, fma(uy, uy, uz * uz));
  const V qx = ux * ia0, qy = uy * ia1, qz = uz * ia2;
  const V q2 = fma(qx, qx, fma(qy, qy, qz * qz));
  const V r = sqrt(r2);
  degenerate = lt(r2, set1(1e-18f));
  return select(degenerate, set1(-g.min_axis), (r - set1(1.0f)) * r / sqrt(q2));
}

double assign_voxels(const VoxelCost& p, const float* x, const float* y, const float* z, int n,
                     const std::uint8_t* guess, const float* init_d, const std::uint8_t* init_s, float* out_d,
                     std::uint8_t* out_s) {
  float weight[kSlots];
  for (int s = 0; s < kSlots; ++s) weight[s] = p.seg[s].sqrt_w;
  const V one = set1(1.0f), zero = set1(0.0f), inside = set1(p.inside_weight), inv_sigma = set1(p.inv_sigma);
  V dist[kSlots], centre_sq[kSlots];
  Sum cost;
  for (int i = 0; i < n; i += kLanes) {
    const V cx = load(x + i), cy = load(y + i), cz = load(z + i);
    // Every listed segment's distance and squared distance from its centre.
    for (int k = 0; k < p.count; ++k) {
      const VoxelSegment& g = p.seg[p.list[k]];
      M degenerate;
      dist[k] = obe_distance(g, cx, cy, cz, degenerate);
      const V ox = cx - set1(g.centre[0]), oy = cy - set1(g.centre[1]), oz = cz - set1(g.centre[2]);
      centre_sq[k] = fma(ox, ox, fma(oy, oy, oz * oz));
    }
    // The start: the given best (partial fits), else the guess when it is
    // listed (else the first listed segment), taken whatever its bound.
    V best_d, best_s, start_s;
    if (init_d) {
      best_d = load(init_d + i);
      best_s = start_s = load_u8(init_s + i);
    } else {
      const V first_s = set1(static_cast<float>(p.list[0]));
      best_d = dist[0];
      best_s = first_s;
      if (guess) {
        const V guessed = load_u8(guess + i);  // before out_s + i is written (they may alias)
        for (int k = 1; k < p.count; ++k) {
          const M here = eq(guessed, set1(static_cast<float>(p.list[k])));
          best_d = select(here, dist[k], best_d);
          best_s = select(here, guessed, best_s);
        }
      }
      start_s = best_s;
    }
    // Then, in list order, a segment takes the voxel when it is closer and
    // its sphere bound does not exceed the best distance so far:
    // |c - centre| <= best + reach (with best + reach > 0).
    for (int k = 0; k < p.count; ++k) {
      const V s = set1(static_cast<float>(p.list[k]));
      const V reach = best_d + set1(p.seg[p.list[k]].reach);
      const M inside_sphere = mand(lt(zero, reach), mnot(lt(reach * reach, centre_sq[k])));
      const M better = mand(mand(lt(dist[k], best_d), inside_sphere), mnot(eq(s, start_s)));
      best_d = select(better, dist[k], best_d);
      best_s = select(better, s, best_s);
    }
    store(out_d + i, best_d);
    store_u8(out_s + i, best_s);
    const V k = lookup16(weight, best_s) * select(lt(best_d, zero), inside, one);
    const V u = best_d * inv_sigma;
    const V r = k * best_d / sqrt(fma(u, u, one));
    cost.add(r * r, first(n - i));
  }
  return cost.total();
}

double assign_rays(const RayCost& p, const float* x, const float* y, int n, const float* init_score,
                   const std::uint8_t* init_s, float* out_score, std::uint8_t* out_s) {
  const V one = set1(1.0f), zero = set1(0.0f), kw = set1(p.sqrt_weight), inv_sigma = set1(p.inv_sigma);
  Sum cost;
  for (int i = 0; i < n; i += kLanes) {
    const V dx = load(x + i), dy = load(y + i);
    V best = init_score ? load(init_score + i) : set1(3.0e38f);
    V best_s = init_score ? load_u8(init_s + i) : zero;
    for (int k = 0; k < p.count; ++k) {
      const int s = p.list[k];
      const RaySegment& g = p.seg[s];
      const V ex = fma(set1(g.n[0]), dx, fma(set1(g.n[1]), dy, set1(g.n[2])));
      const V ey = fma(set1(g.n[3]), dx, fma(set1(g.n[4]), dy, set1(g.n[5])));
      const V ez = fma(set1(g.n[6]), dx, fma(set1(g.n[7]), dy, set1(g.n[8])));
      const V u0x = set1(g.u0[0]), u0y = set1(g.u0[1]), u0z = set1(g.u0[2]);
      const V cx = fms(u0y, ez, u0z * ey), cy = fms(u0z, ex, u0x * ez), cz = fms(u0x, ey, u0y * ex);
      const V c2 = fma(cx, cx, fma(cy, cy, cz * cz));
      const V e2 = fma(ex, ex, fma(ey, ey, ez * ez));
      const V v = set1(g.scale) * (sqrt(c2 / e2) - one);
      const M better = lt(v, best);
      best = select(better, v, best);
      best_s = select(better, set1(static_cast<float>(s)), best_s);
    }
    store(out_score + i, best);
    store_u8(out_s + i, best_s);
    const V u = best * inv_sigma;
    const V r = select(lt(zero, best), kw * best / sqrt(fma(u, u, one)), zero);
    cost.add(r * r, first(n - i));
  }
  return cost.total();
}

void accumulate_voxels(const VoxelSegment& g, float inside_weight, float inv_sigma_f, const float* x, const float* y,
                       const float* z, int n, double* out) {
  const V one = set1(1.0f), zero = set1(0.0f), inside = set1(inside_weight), inv_sigma = set1(inv_sigma_f);
  const V w = set1(g.sqrt_w);
  const V ia0 = set1(g.inv_a[0]), ia1 = set1(g.inv_a[1]), ia2 = set1(g.inv_a[2]);
  V acc[27];
  for (V& a : acc) a = zero;
  for (int i = 0; i < n; i += kLanes) {
    const V cx = load(x + i), cy = load(y + i), cz = load(z + i);
    const V px = fma(set1(g.r[0]), cx, fma(set1(g.r[1]), cy, fma(set1(g.r[2]), cz, set1(g.o[0]))));
    const V py = fma(set1(g.r[3]), cx, fma(set1(g.r[4]), cy, fma(set1(g.r[5]), cz, set1(g.o[1]))));
    const V pz = fma(set1(g.r[6]), cx, fma(set1(g.r[7]), cy, fma(set1(g.r[8]), cz, set1(g.o[2]))));
    const V ux = px * ia0, uy = py * ia1, uz = pz * ia2;
    const V r2 = fma(ux, ux, fma(uy, uy, uz * uz));
    const V qx = ux * ia0, qy = uy * ia1, qz = uz * ia2;
    const V q2 = fma(qx, qx, fma(qy, qy, qz * qz));
    const V r = sqrt(r2), qn = sqrt(q2);
    const V d = (r - one) * r / qn;
    // ellipsoid_distance_inv's gradient: ((2r - 1) / (r qn)) q - ((r^2 - r) / qn^3) q / a^2.
    const V a1 = (r + r - one) / (r * qn);
    const V a2 = (r2 - r) / (q2 * qn);
    const V glx = qx * fnma(a2, ia0 * ia0, a1), gly = qy * fnma(a2, ia1 * ia1, a1), glz = qz * fnma(a2, ia2 * ia2, a1);
    // World gradient R^T g.
    const V gx = fma(set1(g.r[0]), glx, fma(set1(g.r[3]), gly, set1(g.r[6]) * glz));
    const V gy = fma(set1(g.r[1]), glx, fma(set1(g.r[4]), gly, set1(g.r[7]) * glz));
    const V gz = fma(set1(g.r[2]), glx, fma(set1(g.r[5]), gly, set1(g.r[8]) * glz));
    const V k = w * select(lt(d, zero), inside, one);
    const V u = d * inv_sigma;
    const V f = one / sqrt(fma(u, u, one));
    const M valid = mand(first(n - i), mnot(lt(r2, set1(1e-18f))));
    const V scale = select(valid, k * f * f * f, zero);
    const V res = select(valid, k * d * f, zero);
    V phi[6];
    phi[0] = zero - scale * gx;
    phi[1] = zero - scale * gy;
    phi[2] = zero - scale * gz;
    phi[3] = zero - scale * fms(cy, gz, cz * gy);
    phi[4] = zero - scale * fms(cz, gx, cx * gz);
    phi[5] = zero - scale * fms(cx, gy, cy * gx);
    int a = 0;
    for (int col = 0; col < 6; ++col)
      for (int row = col; row < 6; ++row, ++a) acc[a] = fma(phi[row], phi[col], acc[a]);
    for (int j = 0; j < 6; ++j) acc[21 + j] = fma(phi[j], res, acc[21 + j]);
  }
  for (int j = 0; j < 27; ++j) out[j] += hsum(acc[j]);
}
