// A fixed pool of worker threads taking tasks from one queue: the batched
// environment's step (wam_env.envs.vector), where a task is one world's
// control ticks and physics (run_frames). The submitter goes on with other
// work (the next world's command, the last world's observation) while the
// workers run; a thread waiting on a task may run queued tasks itself
// meanwhile, and a pool of no workers is the caller alone, in order.
//
// Tasks are plain data owned by the caller, who keeps a task alive until it
// has waited on it. The queue's storage grows to the largest batch once;
// after that, submitting and waiting allocate nothing.
#pragma once

#include <condition_variable>
#include <cstddef>
#include <exception>
#include <mutex>
#include <thread>
#include <vector>

namespace wamctl {

struct PoolTask {
  void (*run)(PoolTask*) = nullptr;   // called once, on some thread
  bool done = false;                  // set under the pool's lock once run returned
  std::exception_ptr error;           // what run threw, if anything
};

class WorkerPool {
 public:
  explicit WorkerPool(int workers);   // workers >= 0
  ~WorkerPool();                      // runs what is queued, then joins
  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;

  int workers() const { return int(workers_.size()); }

  // Queue a task; returns at once. The task must not be queued already.
  void submit(PoolTask* task);
  // Return once `task` has run; rethrows what the task threw. With `help`
  // (and always in a pool of no workers) this thread runs queued tasks
  // meanwhile; without, it sleeps, which leaves the cores to the workers
  // while the caller has its own work to come back to.
  void wait(PoolTask* task, bool help = true);

 private:
  void work();
  PoolTask* take_locked();            // the queue's oldest task, or null
  void run_one(PoolTask* task, std::unique_lock<std::mutex>& lock);

  std::vector<std::thread> workers_;
  std::mutex mutex_;
  std::condition_variable queued_, finished_;
  std::vector<PoolTask*> queue_;      // FIFO from head_
  std::size_t head_ = 0;
  bool stop_ = false;
};

}  // namespace wamctl
