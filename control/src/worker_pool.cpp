#include "wamctl/worker_pool.hpp"

#include <stdexcept>

namespace wamctl {

WorkerPool::WorkerPool(int workers) {
  if (workers < 0) throw std::invalid_argument("WorkerPool: workers must be >= 0");
  queue_.reserve(16);
  workers_.reserve(size_t(workers));
  for (int i = 0; i < workers; ++i) workers_.emplace_back([this] { work(); });
}

WorkerPool::~WorkerPool() {
  {
    std::lock_guard lock(mutex_);
    stop_ = true;
  }
  queued_.notify_all();
  for (auto& w : workers_) w.join();
  // without workers, what is still queued runs here: a task's owner may be waiting on it
  std::unique_lock lock(mutex_);
  while (PoolTask* t = take_locked()) run_one(t, lock);
}

PoolTask* WorkerPool::take_locked() {
  if (head_ == queue_.size()) return nullptr;
  PoolTask* t = queue_[head_++];
  if (head_ == queue_.size()) {  // drained: reuse the storage from its start
    queue_.clear();
    head_ = 0;
  }
  return t;
}

void WorkerPool::run_one(PoolTask* task, std::unique_lock<std::mutex>& lock) {
  lock.unlock();
  std::exception_ptr error;
  try {
    task->run(task);
  } catch (...) {
    error = std::current_exception();
  }
  lock.lock();
  task->error = error;
  task->done = true;
  finished_.notify_all();
}

void WorkerPool::work() {
  std::unique_lock lock(mutex_);
  for (;;) {
    queued_.wait(lock, [&] { return stop_ || head_ != queue_.size(); });
    if (PoolTask* t = take_locked()) run_one(t, lock);
    else if (stop_) return;
  }
}

void WorkerPool::submit(PoolTask* task) {
  {
    std::lock_guard lock(mutex_);
    task->done = false;
    task->error = nullptr;
    queue_.push_back(task);
  }
  queued_.notify_one();
}

void WorkerPool::wait(PoolTask* task, bool help) {
  help = help || workers_.empty();   // no one else would run it
  std::unique_lock lock(mutex_);
  while (!task->done) {
    if (PoolTask* t = help ? take_locked() : nullptr) run_one(t, lock);
    else finished_.wait(lock, [&] { return task->done || (help && head_ != queue_.size()); });
  }
  if (task->error) std::rethrow_exception(task->error);
}

}  // namespace wamctl
