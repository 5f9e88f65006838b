#pragma once
// Multi-camera frame sets and the fixed-capacity ring between capture and
// processing (PX4 style: plain structs, constant depths, sized at start-up).
//
// Capture thread (producer):                  Processing thread (consumer):
//   FrameGrouper grouper; grouper.init(...)     while (const FrameSet* s = ring.acquire()) {
//   for each dequeued camera frame:               ... use s->image(k) for k in s->present_mask ...
//     grouper.add(k, frame, now);                 ring.release();
//     cam.requeue(frame);                       }
//   grouper.poll(now);  // closes a set whose cameras did not all arrive in time
//
// FrameSetRing is single-producer / single-consumer and lock-free. Its pool
// holds depth + 2 frame sets: one being filled by the producer, one held by
// the consumer, up to `depth` queued. When the queue is full the producer
// takes back the OLDEST queued set (it is dropped and counted): the camera
// side never blocks, the consumer always gets the newest frames.
//
// FrameGrouper groups frames by their driver timestamps: a frame within
// `tolerance_ns` (default half a frame period) of the open set's reference
// time joins it; a newer one closes it; an older one is late (counted,
// dropped). A set closes when every expected camera is in, or `max_wait_ns`
// after it opened (missing frames counted): it never waits forever. Lost
// cameras are taken out of the expected mask so the others are not delayed.
// Sets come out in strictly increasing reference time: with no set open, a
// frame that belongs to the set published last (within its tolerance, from
// a camera that set lacked) or is older than it is late too, never the
// start of an older set.

#include <array>
#include <atomic>
#include <cstdint>
#include <vector>

#include "hullcap/core/image.hpp"
#include "hullcap/core/result.hpp"
#include "hullcap/hal/camera_source.hpp"

namespace hullcap::fw {

constexpr int kMaxCameras = 8;

struct FrameSet {
  std::uint64_t index = 0;            // running set number
  std::int64_t reference_ns = 0;      // driver timestamp of the set's first frame
  std::int64_t first_arrival_ns = 0;  // monotonic time the set's first frame arrived (the set opened)
  std::int64_t last_arrival_ns = 0;   // monotonic time the set's last frame arrived (latency origin)
  std::int64_t closed_ns = 0;         // monotonic time the set was closed and queued
  std::int64_t skew_ns = 0;           // max - min driver timestamp over present cameras
  std::uint32_t present_mask = 0;     // bit k: camera k delivered a frame
  std::uint32_t expected_mask = 0;    // bit k: camera k was expected (streaming)
  int camera_count = 0;
  std::array<std::int64_t, kMaxCameras> timestamp_ns{};
  std::array<std::uint32_t, kMaxCameras> sequence{};
  std::array<std::vector<std::uint8_t>, kMaxCameras> pixels;  // sized at init, w*h*2
  std::array<int, kMaxCameras> width{};
  std::array<int, kMaxCameras> height{};

  bool has(int camera) const { return (present_mask >> camera) & 1u; }
  YuyvView image(int camera) const {
    return {pixels[std::size_t(camera)].data(), width[std::size_t(camera)], height[std::size_t(camera)],
            std::ptrdiff_t(width[std::size_t(camera)]) * 2};
  }
};

class FrameSetRing {
 public:
  // depth >= 1 queued sets; one (width, height) per camera.
  Status init(int depth, int cameras, const std::vector<std::pair<int, int>>& sizes);
  int depth() const { return depth_; }
  int pool_size() const { return int(pool_.size()); }

  // Producer side.
  FrameSet& producer_set() { return pool_[producer_slot_]; }
  // Queues the producer's set and hands the producer a fresh one (a free
  // set, or the oldest queued one, which is then dropped and counted).
  void publish();

  // Consumer side: the oldest queued set, or nullptr when none. The set stays
  // valid until release() (or the next acquire(), which releases it).
  const FrameSet* acquire();
  // The NEWEST queued set; older queued sets are given back unprocessed
  // and counted (skipped()): when processing fell behind, the next set
  // processed is the freshest one, not a stale one (latency).
  const FrameSet* acquire_newest();
  void release();

  std::uint64_t published() const { return published_.load(std::memory_order_relaxed); }
  std::uint64_t dropped() const { return dropped_.load(std::memory_order_relaxed); }
  std::uint64_t consumed() const { return consumed_.load(std::memory_order_relaxed); }
  std::uint64_t skipped() const { return skipped_.load(std::memory_order_relaxed); }
  int queued() const;

 private:
  // Index queues over slot numbers. `full_` has one pusher (producer) and
  // two poppers (consumer, and the producer when it drops the oldest);
  // `free_` is consumer -> producer.
  struct IndexQueue {
    std::vector<std::atomic<std::uint32_t>> slots;
    std::atomic<std::uint64_t> head{0};
    std::atomic<std::uint64_t> tail{0};
    void init(std::size_t capacity);
    bool push(std::uint32_t v);  // single pusher
    bool pop(std::uint32_t& v);  // any number of poppers (CAS on head)
    std::size_t size() const;
  };
  std::vector<FrameSet> pool_;
  IndexQueue full_, free_;
  std::uint32_t producer_slot_ = 0;
  std::int64_t consumer_slot_ = -1;
  int depth_ = 0;
  std::atomic<std::uint64_t> published_{0}, dropped_{0}, consumed_{0}, skipped_{0};
};

struct GrouperStats {
  std::uint64_t sets = 0;             // published
  std::uint64_t complete_sets = 0;    // every expected camera present
  std::uint64_t incomplete_sets = 0;
  std::uint64_t late_frames = 0;      // older than the open set: dropped
  std::uint64_t duplicate_frames = 0; // a camera twice within one set: dropped
  std::array<std::uint64_t, kMaxCameras> missing{};  // expected, not in the set
  std::int64_t last_skew_ns = 0;
  std::int64_t max_skew_ns = 0;
  double mean_skew_ns = 0;            // over all sets with >= 2 cameras
  std::uint64_t skew_samples = 0;
};

class FrameGrouper {
 public:
  // tolerance_ns <= 0: half of `frame_period_ns`; max_wait_ns <= 0: one period.
  Status init(FrameSetRing* ring, int cameras, std::int64_t frame_period_ns, std::int64_t tolerance_ns = 0,
              std::int64_t max_wait_ns = 0);
  // Which cameras a set waits for (streaming ones); applies from the next check.
  void set_expected(std::uint32_t mask) { expected_mask_ = mask; }
  std::uint32_t expected() const { return expected_mask_; }
  // A frame from camera `camera`, copied into the open set (the caller
  // requeues the driver buffer right after). Returns false when dropped.
  bool add(int camera, const hal::CameraFrame& frame, std::int64_t now_ns);
  // Closes the open set if it waited max_wait_ns; call after each poll cycle.
  void poll(std::int64_t now_ns);
  // Publishes the open set now (shutdown).
  void flush();
  const GrouperStats& stats() const { return stats_; }
  std::int64_t tolerance_ns() const { return tolerance_ns_; }
  std::int64_t max_wait_ns() const { return max_wait_ns_; }
  bool open() const { return open_; }
  // When poll() will close the open set at the latest; -1 when none is open.
  std::int64_t deadline_ns() const { return open_ ? opened_at_ns_ + max_wait_ns_ : -1; }

 private:
  void close_open_set(std::int64_t now_ns);
  void open_set(std::int64_t reference_ns, std::int64_t now_ns);
  FrameSetRing* ring_ = nullptr;
  int cameras_ = 0;
  std::int64_t tolerance_ns_ = 0;
  std::int64_t max_wait_ns_ = 0;
  std::uint32_t expected_mask_ = 0;
  bool open_ = false;
  std::int64_t opened_at_ns_ = 0;
  std::int64_t min_ts_ = 0, max_ts_ = 0;
  std::uint64_t next_index_ = 0;
  // The set published last: its reference time and cameras (ordering).
  bool published_any_ = false;
  std::int64_t last_reference_ns_ = 0;
  std::uint32_t last_present_mask_ = 0;
  GrouperStats stats_;
};

}  // namespace hullcap::fw
