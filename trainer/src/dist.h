// Data-parallel training over MPI (docs/training.md, "Data-parallel training").
//
// The one place that knows MPI. Comm::world() is the process group: under
// `mpirun -np K` (built with SSC_WITH_MPI) it is MPI_COMM_WORLD, otherwise --
// built without MPI, or started without a launcher -- it is one process and
// every collective is the identity. Only the calling thread talks to MPI
// (MPI_THREAD_FUNNELED); OpenMP threads never do.
//
// Reductions are deterministic and identical on every process: the
// contributions are all-gathered and summed in rank order (in double), so the
// result does not depend on MPI's reduction algorithm and every process
// applies bit-identical updates.
//
// Also here: synchronised batch norm (training mode) over the processes, whose
// statistics and backward reductions are those of the whole global batch.
#pragma once
#include <cstddef>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "backward_ops.h"

namespace ssc::train::dist {

// True when this build has MPI support (SSC_WITH_MPI found MPI).
bool built_with_mpi();

class Comm {
 public:
  // The process group of this run; MPI is initialised on the first call when
  // the process was started by an MPI launcher, and finalised at exit.
  static Comm& world();

  int rank() const { return rank_; }
  int size() const { return size_; }
  // Processes of this run on this machine (to split the cores between them).
  int local_size() const { return local_size_; }
  bool distributed() const { return size_ > 1; }

  // In place, over every process: v[i] = sum over ranks (in rank order).
  void allreduce_sum(double* v, size_t n) const;
  void allreduce_sum(float* v, size_t n) const;  // summed in double, rounded once
  // Bytes of `root` to every process; `data` is resized on the others.
  void broadcast(std::vector<uint8_t>& data, int root = 0) const;
  void broadcast(std::string& s, int root = 0) const;
  void barrier() const;
  // Ends every process of the run (MPI_Abort) after `message` was printed to
  // stderr by this one. Never returns.
  [[noreturn]] void abort(const std::string& message) const;

 private:
  Comm() = default;
  int rank_ = 0, size_ = 1, local_size_ = 1;
  bool mpi_ = false;
};

// Sums a vector of doubles over the processes taking part (in place).
using Reducer = std::function<void(double* v, size_t n)>;

// Batch norm in training mode over a batch split across processes: `reduce`
// sums the per-channel partial sums of every process, so mean, variance and
// the backward sums are those of the concatenated batch. Same outputs as
// batchnorm_train_forward / batchnorm_train_backward on the whole batch (up to
// the order of floating-point summation). `count` receives the global number
// of values per channel (n * rows summed over processes) for backward.
template <class T>
void sync_batchnorm_forward(const Batch<T>& in, const T* gamma, const T* beta, double eps, Batch<T>& out,
                            std::vector<double>& mean, std::vector<double>& invstd,
                            std::vector<double>& var_unbiased, double& count, const Reducer& reduce, int threads);
template <class T>
void sync_batchnorm_backward(const Batch<T>& in, const Batch<T>& dout, const T* gamma,
                             const std::vector<double>& mean, const std::vector<double>& invstd, double count,
                             Batch<T>& din, T* dgamma, T* dbeta, const Reducer& reduce, int threads);

}  // namespace ssc::train::dist
