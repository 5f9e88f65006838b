// Frame-set ring (drop oldest, never block) and timestamp grouping.
#include <catch2/catch.hpp>

#include <atomic>
#include <cstring>
#include <thread>
#include <vector>

#include "frame_set.hpp"

using hullcap::fw::FrameGrouper;
using hullcap::fw::FrameSet;
using hullcap::fw::FrameSetRing;
using hullcap::hal::CameraFrame;

namespace {
constexpr int kW = 8, kH = 4;
constexpr std::int64_t kPeriod = 40'000'000;

struct FakeFrame {
  std::vector<std::uint8_t> bytes = std::vector<std::uint8_t>(kW * kH * 2);
  CameraFrame frame(std::int64_t t, std::uint8_t fill, std::uint32_t seq = 0) {
    std::memset(bytes.data(), fill, bytes.size());
    CameraFrame f;
    f.image = {bytes.data(), kW, kH, kW * 2};
    f.timestamp_ns = t;
    f.sequence = seq;
    return f;
  }
};

std::vector<std::pair<int, int>> sizes(int n) { return std::vector<std::pair<int, int>>(std::size_t(n), {kW, kH}); }
}  // namespace

TEST_CASE("ring keeps the newest sets and counts the dropped oldest") {
  FrameSetRing ring;
  REQUIRE(ring.init(3, 1, sizes(1)).ok());
  CHECK(ring.pool_size() == 5);
  for (int i = 0; i < 10; ++i) {
    ring.producer_set().index = std::uint64_t(i);
    ring.publish();
  }
  CHECK(ring.published() == 10);
  CHECK(ring.dropped() == 7);
  CHECK(ring.queued() == 3);
  std::vector<std::uint64_t> got;
  while (const FrameSet* s = ring.acquire()) got.push_back(s->index);
  ring.release();
  CHECK(got == std::vector<std::uint64_t>{7, 8, 9});
  CHECK(ring.acquire() == nullptr);
}

TEST_CASE("ring never hands the producer the set the consumer holds") {
  FrameSetRing ring;
  REQUIRE(ring.init(1, 1, sizes(1)).ok());
  ring.producer_set().index = 1;
  ring.publish();
  const FrameSet* held = ring.acquire();
  REQUIRE(held != nullptr);
  CHECK(held->index == 1);
  for (int i = 2; i < 20; ++i) {
    REQUIRE(&ring.producer_set() != held);
    ring.producer_set().index = std::uint64_t(i);
    ring.publish();
  }
  CHECK(held->index == 1);  // untouched while held
  const FrameSet* next = ring.acquire();
  REQUIRE(next != nullptr);
  CHECK(next->index == 19);
}

TEST_CASE("ring under a real producer and consumer thread loses nothing it does not count") {
  FrameSetRing ring;
  REQUIRE(ring.init(2, 1, sizes(1)).ok());
  constexpr std::uint64_t kSets = 200000;
  std::atomic<bool> done{false};
  std::uint64_t received = 0, out_of_order = 0, last = 0;
  bool corrupt = false;
  std::thread consumer([&] {
    for (;;) {
      const FrameSet* s = ring.acquire();
      if (!s) {
        if (done.load()) {
          s = ring.acquire();
          if (!s) break;
        } else {
          std::this_thread::yield();
          continue;
        }
      }
      // The producer wrote the index into the pixels too: a torn set shows.
      std::uint64_t in_pixels = 0;
      std::memcpy(&in_pixels, s->pixels[0].data(), sizeof in_pixels);
      if (in_pixels != s->index) corrupt = true;
      if (received && s->index <= last) ++out_of_order;
      last = s->index;
      ++received;
    }
    ring.release();
  });
  for (std::uint64_t i = 1; i <= kSets; ++i) {
    FrameSet& s = ring.producer_set();
    s.index = i;
    std::memcpy(s.pixels[0].data(), &i, sizeof i);
    ring.publish();
  }
  done = true;
  consumer.join();
  CHECK_FALSE(corrupt);
  CHECK(out_of_order == 0);
  CHECK(received + ring.dropped() == kSets);
  CHECK(last == kSets);
}

TEST_CASE("newest-first consumer: takes the newest queued set, gives the older ones back, counts them") {
  FrameSetRing ring;
  REQUIRE(ring.init(3, 1, sizes(1)).ok());
  for (int i = 1; i <= 3; ++i) {
    ring.producer_set().index = std::uint64_t(i);
    ring.publish();
  }
  const FrameSet* s = ring.acquire_newest();
  REQUIRE(s != nullptr);
  CHECK(s->index == 3);
  CHECK(ring.skipped() == 2);
  CHECK(ring.dropped() == 0);
  CHECK(ring.queued() == 0);
  // The skipped sets are free again: the producer fills the whole queue
  // without dropping, and never the set the consumer holds.
  for (int i = 4; i <= 6; ++i) {
    REQUIRE(&ring.producer_set() != s);
    ring.producer_set().index = std::uint64_t(i);
    ring.publish();
  }
  CHECK(ring.dropped() == 0);
  CHECK(s->index == 3);
  const FrameSet* t = ring.acquire_newest();
  REQUIRE(t != nullptr);
  CHECK(t->index == 6);
  CHECK(ring.skipped() == 4);
  CHECK(ring.acquire_newest() == nullptr);
}

TEST_CASE("newest-first consumer under a real producer thread: no torn set, in order, everything counted") {
  FrameSetRing ring;
  REQUIRE(ring.init(2, 1, sizes(1)).ok());
  constexpr std::uint64_t kSets = 200000;
  std::atomic<bool> done{false};
  std::uint64_t received = 0, out_of_order = 0, last = 0;
  bool corrupt = false;
  std::thread consumer([&] {
    for (;;) {
      const FrameSet* s = ring.acquire_newest();
      if (!s) {
        if (done.load()) {
          s = ring.acquire_newest();
          if (!s) break;
        } else {
          std::this_thread::yield();
          continue;
        }
      }
      std::uint64_t in_pixels = 0;
      std::memcpy(&in_pixels, s->pixels[0].data(), sizeof in_pixels);
      if (in_pixels != s->index) corrupt = true;
      if (received && s->index <= last) ++out_of_order;
      last = s->index;
      ++received;
    }
    ring.release();
  });
  for (std::uint64_t i = 1; i <= kSets; ++i) {
    FrameSet& s = ring.producer_set();
    s.index = i;
    std::memcpy(s.pixels[0].data(), &i, sizeof i);
    ring.publish();
  }
  done = true;
  consumer.join();
  CHECK_FALSE(corrupt);
  CHECK(out_of_order == 0);
  CHECK(received + ring.dropped() + ring.skipped() == kSets);
  CHECK(last == kSets);
}

TEST_CASE("grouper makes one set per period from frames within tolerance") {
  FrameSetRing ring;
  REQUIRE(ring.init(8, 3, sizes(3)).ok());
  FrameGrouper g;
  REQUIRE(g.init(&ring, 3, kPeriod).ok());
  CHECK(g.tolerance_ns() == kPeriod / 2);
  FakeFrame f[3];
  std::int64_t now = 1'000'000'000;
  for (int n = 0; n < 4; ++n) {
    std::int64_t t = now + n * kPeriod;
    CHECK(g.add(0, f[0].frame(t, 10), t));
    CHECK(g.add(2, f[2].frame(t + 3'000'000, 12), t + 3'000'000));
    CHECK(g.add(1, f[1].frame(t - 2'000'000, 11), t + 4'000'000));
  }
  CHECK(g.stats().sets == 4);
  CHECK(g.stats().complete_sets == 4);
  CHECK(g.stats().max_skew_ns == 5'000'000);
  const FrameSet* s = ring.acquire();
  REQUIRE(s);
  CHECK(s->present_mask == 0b111);
  CHECK(s->image(1).data[0] == 11);
  CHECK(s->image(2).data[5] == 12);
}

TEST_CASE("grouper: a missing camera closes the set after max wait, counted, not waited on forever") {
  FrameSetRing ring;
  REQUIRE(ring.init(8, 3, sizes(3)).ok());
  FrameGrouper g;
  REQUIRE(g.init(&ring, 3, kPeriod).ok());
  FakeFrame f[3];
  std::int64_t t = 5'000'000'000;
  g.add(0, f[0].frame(t, 1), t);
  g.add(1, f[1].frame(t, 1), t);
  g.poll(t + kPeriod / 2);
  CHECK(g.stats().sets == 0);  // still waiting within the budget
  g.poll(t + kPeriod + 1);
  CHECK(g.stats().sets == 1);
  CHECK(g.stats().incomplete_sets == 1);
  CHECK(g.stats().missing[2] == 1);
  const FrameSet* s = ring.acquire();
  REQUIRE(s);
  CHECK(s->present_mask == 0b011);
  CHECK(s->expected_mask == 0b111);
  // A newer frame also closes an open set at once.
  g.add(0, f[0].frame(t + kPeriod, 1), t + kPeriod);
  g.add(0, f[0].frame(t + 2 * kPeriod, 1), t + 2 * kPeriod);
  CHECK(g.stats().sets == 2);
  CHECK(g.stats().missing[1] == 1);
  // A late frame (older than the open set) is dropped and counted.
  CHECK_FALSE(g.add(1, f[1].frame(t, 1), t + 2 * kPeriod));
  CHECK(g.stats().late_frames == 1);
}

TEST_CASE("grouper: a lost camera taken out of the expected mask does not delay the others") {
  FrameSetRing ring;
  REQUIRE(ring.init(8, 3, sizes(3)).ok());
  FrameGrouper g;
  REQUIRE(g.init(&ring, 3, kPeriod).ok());
  g.set_expected(0b101);
  FakeFrame f[3];
  std::int64_t t = 9'000'000'000;
  g.add(0, f[0].frame(t, 1), t);
  g.add(2, f[2].frame(t, 1), t);
  CHECK(g.stats().sets == 1);  // complete without camera 1
  CHECK(g.stats().complete_sets == 1);
  CHECK(g.stats().missing[1] == 0);
}

TEST_CASE("ring and grouper reject bad sizes at configuration time") {
  FrameSetRing ring;
  CHECK_FALSE(ring.init(0, 1, sizes(1)).ok());
  CHECK_FALSE(ring.init(2, 9, sizes(9)).ok());
  CHECK_FALSE(ring.init(2, 1, {{7, 4}}).ok());
  REQUIRE(ring.init(2, 1, sizes(1)).ok());
  FrameGrouper g;
  CHECK_FALSE(g.init(&ring, 1, 0).ok());
  REQUIRE(g.init(&ring, 1, kPeriod).ok());
  std::vector<std::uint8_t> big(16 * 4 * 2);
  CameraFrame wrong;
  wrong.image = {big.data(), 16, 4, 32};
  CHECK_FALSE(g.add(0, wrong, 0));
}
