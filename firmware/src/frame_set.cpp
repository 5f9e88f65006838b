#include "frame_set.hpp"

#include <algorithm>
#include <cstring>

namespace hullcap::fw {

void FrameSetRing::IndexQueue::init(std::size_t capacity) {
  slots = std::vector<std::atomic<std::uint32_t>>(capacity);
  head.store(0);
  tail.store(0);
}

bool FrameSetRing::IndexQueue::push(std::uint32_t v) {
  std::uint64_t t = tail.load(std::memory_order_relaxed);
  std::uint64_t h = head.load(std::memory_order_acquire);
  if (t - h >= slots.size()) return false;
  slots[t % slots.size()].store(v, std::memory_order_relaxed);
  tail.store(t + 1, std::memory_order_release);
  return true;
}

bool FrameSetRing::IndexQueue::pop(std::uint32_t& v) {
  std::uint64_t h = head.load(std::memory_order_acquire);
  for (;;) {
    std::uint64_t t = tail.load(std::memory_order_acquire);
    if (h >= t) return false;
    std::uint32_t value = slots[h % slots.size()].load(std::memory_order_relaxed);
    // If another popper took h first, the CAS fails and h is refreshed; the
    // slot value we read is then discarded.
    if (head.compare_exchange_weak(h, h + 1, std::memory_order_acq_rel, std::memory_order_acquire)) {
      v = value;
      return true;
    }
  }
}

std::size_t FrameSetRing::IndexQueue::size() const {
  std::uint64_t h = head.load(std::memory_order_acquire);
  std::uint64_t t = tail.load(std::memory_order_acquire);
  return t > h ? std::size_t(t - h) : 0;
}

Status FrameSetRing::init(int depth, int cameras, const std::vector<std::pair<int, int>>& sizes) {
  if (depth < 1 || depth > 64) return make_error("frame ring", "depth", "expected 1..64");
  if (cameras < 1 || cameras > kMaxCameras || int(sizes.size()) != cameras)
    return make_error("frame ring", "cameras", "expected 1.." + std::to_string(kMaxCameras) + " cameras with sizes");
  depth_ = depth;
  const int pool = depth + 2;
  pool_ = std::vector<FrameSet>(std::size_t(pool));
  for (auto& set : pool_) {
    set.camera_count = cameras;
    for (int k = 0; k < cameras; ++k) {
      auto [w, h] = sizes[std::size_t(k)];
      if (w <= 0 || h <= 0 || w % 2) return make_error("frame ring", "camera " + std::to_string(k), "bad frame size");
      set.width[std::size_t(k)] = w;
      set.height[std::size_t(k)] = h;
      set.pixels[std::size_t(k)].assign(std::size_t(w) * std::size_t(h) * 2, 0);
    }
  }
  full_.init(std::size_t(depth));
  free_.init(std::size_t(pool));
  producer_slot_ = 0;
  consumer_slot_ = -1;
  for (int i = 1; i < pool; ++i) free_.push(std::uint32_t(i));
  published_ = dropped_ = consumed_ = skipped_ = 0;
  return {};
}

void FrameSetRing::publish() {
  std::uint32_t filled = producer_slot_;
  std::uint32_t next = 0;
  for (;;) {
    if (full_.size() >= std::size_t(depth_)) {
      if (full_.pop(next)) {
        dropped_.fetch_add(1, std::memory_order_relaxed);
        break;
      }
      continue;
    }
    if (free_.pop(next)) break;
    if (full_.pop(next)) {
      dropped_.fetch_add(1, std::memory_order_relaxed);
      break;
    }
  }
  full_.push(filled);
  producer_slot_ = next;
  published_.fetch_add(1, std::memory_order_relaxed);
}

const FrameSet* FrameSetRing::acquire() {
  release();  // first, so the consumer never holds two sets
  std::uint32_t slot = 0;
  if (!full_.pop(slot)) return nullptr;
  consumer_slot_ = slot;
  consumed_.fetch_add(1, std::memory_order_relaxed);
  return &pool_[slot];
}

const FrameSet* FrameSetRing::acquire_newest() {
  release();
  std::uint32_t slot = 0;
  if (!full_.pop(slot)) return nullptr;
  std::uint32_t newer = 0;
  // Only this consumer and the producer (dropping the oldest) pop `full_`;
  // each set popped here but not kept goes straight back to `free_`.
  while (full_.size() > 0 && full_.pop(newer)) {
    free_.push(slot);
    skipped_.fetch_add(1, std::memory_order_relaxed);
    slot = newer;
  }
  consumer_slot_ = slot;
  consumed_.fetch_add(1, std::memory_order_relaxed);
  return &pool_[slot];
}

void FrameSetRing::release() {
  if (consumer_slot_ < 0) return;
  free_.push(std::uint32_t(consumer_slot_));
  consumer_slot_ = -1;
}

int FrameSetRing::queued() const { return int(full_.size()); }

// ---------------------------------------------------------------------------

Status FrameGrouper::init(FrameSetRing* ring, int cameras, std::int64_t frame_period_ns, std::int64_t tolerance_ns,
                          std::int64_t max_wait_ns) {
  if (!ring || cameras < 1 || cameras > kMaxCameras) return make_error("frame grouper", "", "bad camera count");
  if (frame_period_ns <= 0) return make_error("frame grouper", "", "frame period must be positive");
  ring_ = ring;
  cameras_ = cameras;
  tolerance_ns_ = tolerance_ns > 0 ? tolerance_ns : frame_period_ns / 2;
  max_wait_ns_ = max_wait_ns > 0 ? max_wait_ns : frame_period_ns;
  expected_mask_ = (cameras >= 32) ? 0xffffffffu : ((1u << cameras) - 1u);
  open_ = false;
  next_index_ = 0;
  published_any_ = false;
  last_reference_ns_ = 0;
  last_present_mask_ = 0;
  stats_ = {};
  return {};
}

void FrameGrouper::open_set(std::int64_t reference_ns, std::int64_t now_ns) {
  FrameSet& s = ring_->producer_set();
  s.index = next_index_++;
  s.reference_ns = reference_ns;
  s.present_mask = 0;
  s.expected_mask = expected_mask_;
  s.skew_ns = 0;
  s.first_arrival_ns = now_ns;
  opened_at_ns_ = now_ns;
  min_ts_ = max_ts_ = reference_ns;
  open_ = true;
}

void FrameGrouper::close_open_set(std::int64_t now_ns) {
  if (!open_) return;
  FrameSet& s = ring_->producer_set();
  s.closed_ns = now_ns;
  s.expected_mask = expected_mask_ | s.present_mask;
  s.skew_ns = max_ts_ - min_ts_;
  std::uint32_t missing = expected_mask_ & ~s.present_mask;
  for (int k = 0; k < cameras_; ++k)
    if ((missing >> k) & 1u) ++stats_.missing[std::size_t(k)];
  if (missing) ++stats_.incomplete_sets;
  else ++stats_.complete_sets;
  if (__builtin_popcount(s.present_mask) >= 2) {
    stats_.last_skew_ns = s.skew_ns;
    stats_.max_skew_ns = std::max(stats_.max_skew_ns, s.skew_ns);
    ++stats_.skew_samples;
    stats_.mean_skew_ns += (double(s.skew_ns) - stats_.mean_skew_ns) / double(stats_.skew_samples);
  }
  ++stats_.sets;
  open_ = false;
  published_any_ = true;
  last_reference_ns_ = s.reference_ns;
  last_present_mask_ = s.present_mask;
  ring_->publish();
}

bool FrameGrouper::add(int camera, const hal::CameraFrame& frame, std::int64_t now_ns) {
  if (camera < 0 || camera >= cameras_ || frame.image.data == nullptr) return false;
  const std::int64_t t = frame.timestamp_ns;
  if (open_) {
    FrameSet& s = ring_->producer_set();
    const bool already = s.has(camera);
    if (t > s.reference_ns + tolerance_ns_ || (already && t > s.reference_ns)) {
      close_open_set(now_ns);  // a newer frame: the open set is done
    } else if (t < s.reference_ns - tolerance_ns_) {
      ++stats_.late_frames;
      return false;
    } else if (already) {
      ++stats_.duplicate_frames;
      return false;
    }
  }
  if (!open_ && published_any_ && t <= last_reference_ns_ + tolerance_ns_) {
    // No set open, and the frame is not newer than the set published last:
    // it belongs to that set (published, maybe already processed or
    // skipped) or to an older one. Only a camera that was in that set may
    // start the next one with a later timestamp (as a second frame of one
    // camera closes an open set above); anything else is late.
    const bool was_in_last = (last_present_mask_ >> camera) & 1u;
    if (!(was_in_last && t > last_reference_ns_)) {
      ++stats_.late_frames;
      return false;
    }
  }
  if (!open_) open_set(t, now_ns);
  FrameSet& s = ring_->producer_set();
  const std::size_t k = std::size_t(camera);
  if (frame.image.width != s.width[k] || frame.image.height != s.height[k]) return false;
  const std::size_t row_bytes = std::size_t(s.width[k]) * 2;
  std::uint8_t* dst = s.pixels[k].data();
  if (frame.image.stride_bytes == std::ptrdiff_t(row_bytes)) {
    std::memcpy(dst, frame.image.data, row_bytes * std::size_t(s.height[k]));
  } else {
    for (int y = 0; y < s.height[k]; ++y) std::memcpy(dst + row_bytes * std::size_t(y), frame.image.row(y), row_bytes);
  }
  s.timestamp_ns[k] = t;
  s.sequence[k] = frame.sequence;
  s.present_mask |= 1u << camera;
  s.last_arrival_ns = now_ns;
  min_ts_ = std::min(min_ts_, t);
  max_ts_ = std::max(max_ts_, t);
  if ((s.present_mask & expected_mask_) == expected_mask_) close_open_set(now_ns);
  return true;
}

void FrameGrouper::poll(std::int64_t now_ns) {
  if (!open_) return;
  FrameSet& s = ring_->producer_set();
  if ((s.present_mask & expected_mask_) == expected_mask_ || now_ns - opened_at_ns_ >= max_wait_ns_) close_open_set(now_ns);
}

void FrameGrouper::flush() { close_open_set(opened_at_ns_); }

}  // namespace hullcap::fw
