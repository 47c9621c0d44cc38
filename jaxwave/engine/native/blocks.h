// Rows in blocks over XLA's intra-op threads, and the custom call's buffers.
#pragma once

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>

#include "xla/ffi/api/ffi.h"

namespace jaxwave {
namespace {

namespace ffi = xla::ffi;

constexpr int64_t kRowBlock = 64;   // rows a thread takes at a time

// What the threads of one InBlocks call share. It lives on the heap: a
// helper the pool starts only after the call has returned finds no block
// left and touches nothing else.
template <typename T>
struct Blocks {
  std::atomic<int64_t> next{0}, active{0};
  std::mutex mutex;
  std::condition_variable idle;
  T largest = 0;
};

// Runs work(begin, end) on blocks of rows, over the pool's threads and the
// calling thread; returns the largest of the values the blocks return. The
// caller takes blocks itself and then waits only for helpers that are
// working on one, never for a task still queued: other custom calls (one
// per device of a sharded run) may hold every thread of the pool.
template <typename T, typename Work>
T InBlocks(ffi::ThreadPool& pool, int64_t rows, Work work) {
  int64_t blocks = (rows + kRowBlock - 1) / kRowBlock;
  int64_t helpers = std::min<int64_t>(std::max<int64_t>(pool.num_threads(), 1), blocks) - 1;
  auto shared = std::make_shared<Blocks<T>>();
  auto take = [shared, blocks, rows, &work] {
    T value = 0;
    for (int64_t b = shared->next++; b < blocks; b = shared->next++)
      value = std::max(value, work(b * kRowBlock, std::min(rows, (b + 1) * kRowBlock)));
    return value;
  };
  for (int64_t t = 0; t < helpers; ++t) {
    pool.Schedule([shared, blocks, take] {
      ++shared->active;   // before looking for a block: the caller waits while it is counted
      T value = shared->next < blocks ? take() : T(0);
      std::lock_guard<std::mutex> lock(shared->mutex);
      shared->largest = std::max(shared->largest, value);
      if (--shared->active == 0) shared->idle.notify_all();
    });
  }
  T value = take();
  std::unique_lock<std::mutex> lock(shared->mutex);
  shared->idle.wait(lock, [&] { return shared->active == 0; });
  return std::max(shared->largest, value);
}

template <typename T>
const T* In(const ffi::AnyBuffer& b) {
  return b.element_count() ? reinterpret_cast<const T*>(b.untyped_data()) : nullptr;
}

template <typename T>
T* Out(ffi::Result<ffi::AnyBuffer>& b) {
  return b->element_count() ? reinterpret_cast<T*>(b->untyped_data()) : nullptr;
}

}  // namespace
}  // namespace jaxwave
