// Frame-set ring (drop oldest, never block) and timestamp grouping.
#include <catch2/catch.hpp>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <cstring>
#include <random>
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

TEST_CASE("grouper: sets come out in increasing time, a late frame of a published set is counted and never makes a set") {
  FrameSetRing ring;
  REQUIRE(ring.init(8, 3, sizes(3)).ok());
  FrameGrouper g;
  REQUIRE(g.init(&ring, 3, kPeriod).ok());
  FakeFrame f[3];
  std::vector<std::int64_t> references;
  auto drain = [&] {
    while (const FrameSet* s = ring.acquire()) references.push_back(s->reference_ns);
    ring.release();
  };
  const std::int64_t t = 20'000'000'000;
  // Camera 2 is away: a set of cameras 0 and 1 at t is complete and published.
  g.set_expected(0b011);
  REQUIRE(g.add(0, f[0].frame(t, 1), t));
  REQUIRE(g.add(1, f[1].frame(t, 1), t + 1'000'000));
  drain();
  REQUIRE(references.size() == 1);
  // Camera 2 comes back and first hands over its backlog: a frame one period
  // older than the published set, then one of the published set's time.
  g.set_expected(0b111);
  CHECK_FALSE(g.add(2, f[2].frame(t - kPeriod, 2), t + 2'000'000));
  CHECK_FALSE(g.add(2, f[2].frame(t + 3'000'000, 2), t + 3'000'000));  // within the published set's tolerance
  CHECK(g.stats().late_frames == 2);
  CHECK_FALSE(g.open());
  g.poll(t + 10 * kPeriod);
  drain();
  CHECK(references.size() == 1);  // no set older than (or as old as) the published one
  // A set closed by its wait; the missing camera's frame arrives afterwards.
  const std::int64_t t2 = t + kPeriod;
  REQUIRE(g.add(0, f[0].frame(t2, 1), t2));
  REQUIRE(g.add(1, f[1].frame(t2, 1), t2));
  g.poll(t2 + kPeriod + 1);
  drain();
  REQUIRE(references.size() == 2);
  CHECK_FALSE(g.add(2, f[2].frame(t2, 2), t2 + kPeriod + 2));
  CHECK(g.stats().late_frames == 3);
  // A camera that was in the last set may open the next one slightly later
  // (as a second frame of one camera closes an open set).
  REQUIRE(g.add(0, f[0].frame(t2 + 15'000'000, 1), t2 + kPeriod + 3));
  CHECK(g.open());
  // Then normal sets again, in order.
  const std::int64_t t3 = t2 + 2 * kPeriod;
  for (int k = 0; k < 3; ++k) REQUIRE(g.add(k, f[k].frame(t3, 3), t3 + 1000 * k));
  drain();
  REQUIRE(references.size() == 4);
  for (std::size_t i = 1; i < references.size(); ++i) CHECK(references[i] > references[i - 1]);
}

TEST_CASE("grouper under random arrival delays: strictly increasing sets, every frame in a set or counted") {
  // Three cameras, each delivering its frames in order but with random
  // delays up to 2.5 periods (a loaded capture thread, a camera with a
  // backlog after a reconnect): the sets that come out never go back in
  // time, and no frame is lost without being counted.
  FrameSetRing ring;
  REQUIRE(ring.init(8, 3, sizes(3)).ok());
  FrameGrouper g;
  REQUIRE(g.init(&ring, 3, kPeriod).ok());
  FakeFrame f[3];
  std::mt19937 rng(12345);
  std::uniform_int_distribution<std::int64_t> delay(0, 5 * kPeriod / 2);
  std::uniform_int_distribution<int> jitter(-3'000'000, 3'000'000);
  struct Arrival {
    std::int64_t at, t;
    int camera;
  };
  std::vector<Arrival> arrivals;
  const std::int64_t t0 = 30'000'000'000;
  const int frames = 3000;
  for (int k = 0; k < 3; ++k) {
    std::int64_t previous = 0;
    for (int n = 0; n < frames; ++n) {
      const std::int64_t t = t0 + n * kPeriod + jitter(rng);
      const std::int64_t at = std::max(previous, t + (n % 97 < 90 ? delay(rng) / 8 : delay(rng)));
      arrivals.push_back({at, t, k});
      previous = at;
    }
  }
  std::stable_sort(arrivals.begin(), arrivals.end(), [](const Arrival& a, const Arrival& b) { return a.at < b.at; });
  std::int64_t last_reference = 0;
  std::uint64_t sets = 0, framed = 0, out_of_order = 0;
  auto drain = [&] {
    while (const FrameSet* s = ring.acquire()) {
      if (sets > 0 && s->reference_ns <= last_reference) ++out_of_order;
      last_reference = s->reference_ns;
      ++sets;
      framed += std::uint64_t(__builtin_popcount(s->present_mask));
    }
    ring.release();
  };
  for (const auto& a : arrivals) {
    g.add(a.camera, f[a.camera].frame(a.t, 1), a.at);
    g.poll(a.at);
    drain();
  }
  g.flush();
  drain();
  const auto& st = g.stats();
  std::printf("random delays: %llu sets (%llu complete), %llu frames in sets, %llu late, %llu duplicate of %d\n",
              static_cast<unsigned long long>(sets), static_cast<unsigned long long>(st.complete_sets),
              static_cast<unsigned long long>(framed), static_cast<unsigned long long>(st.late_frames),
              static_cast<unsigned long long>(st.duplicate_frames), 3 * frames);
  CHECK(out_of_order == 0);
  CHECK(sets == st.sets);
  CHECK(framed + st.late_frames + st.duplicate_frames == std::uint64_t(3 * frames));
  CHECK(st.late_frames > 0);         // the delays did make frames late
  CHECK(sets > std::uint64_t(frames / 2));  // and most periods still made a set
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
