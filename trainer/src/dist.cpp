// Data-parallel training: the communicator and synchronised batch norm (dist.h).
#include "dist.h"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>

#include "ssc/formats/error.h"

#if SSC_HAVE_MPI
// The C API only (Open MPI's and MPICH's deprecated C++ bindings would need
// their C++ library).
#define OMPI_SKIP_MPICXX 1
#define MPICH_SKIP_MPICXX 1
#include <mpi.h>
#endif

namespace ssc::train::dist {

bool built_with_mpi() { return SSC_HAVE_MPI != 0; }

namespace {

#if SSC_HAVE_MPI
// Started by an MPI launcher (Open MPI's mpirun, or a PMI/PMIx one such as
// srun or MPICH's hydra)? Without one, MPI is never initialised: a plain
// `ssc train` must not try to reach a launcher or start daemons.
bool launched_by_mpi() {
  for (const char* v : {"OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_RANK", "PMI_SIZE"})
    if (std::getenv(v)) return true;
  return false;
}

// Finalises MPI when the process exits normally (static destruction).
struct MpiSession {
  bool active = false;
  ~MpiSession() {
    int finalized = 0;
    MPI_Finalized(&finalized);
    if (active && !finalized) MPI_Finalize();
  }
};

// Elements per collective call: bounds the all-gather buffer (size x chunk)
// to 32 MiB of doubles and keeps counts far below INT_MAX.
size_t gather_chunk(int size) { return std::max<size_t>(1, (size_t(1) << 22) / size_t(size)); }
#endif

}  // namespace

Comm& Comm::world() {
  static Comm comm = [] {
    Comm c;
#if SSC_HAVE_MPI
    static MpiSession session;
    if (launched_by_mpi()) {
      int initialized = 0;
      MPI_Initialized(&initialized);
      if (!initialized) {
        int provided = 0;
        if (MPI_Init_thread(nullptr, nullptr, MPI_THREAD_FUNNELED, &provided) != MPI_SUCCESS)
          throw Error("MPI: MPI_Init_thread failed");
        session.active = true;
      }
      c.mpi_ = true;
      MPI_Comm_rank(MPI_COMM_WORLD, &c.rank_);
      MPI_Comm_size(MPI_COMM_WORLD, &c.size_);
      MPI_Comm node;
      MPI_Comm_split_type(MPI_COMM_WORLD, MPI_COMM_TYPE_SHARED, c.rank_, MPI_INFO_NULL, &node);
      MPI_Comm_size(node, &c.local_size_);
      MPI_Comm_free(&node);
    }
#else
    // Several copies of a build without MPI under mpirun would each train
    // alone into the same files: refuse.
    for (const char* v : {"OMPI_COMM_WORLD_SIZE", "PMI_SIZE"})
      if (const char* n = std::getenv(v); n && std::atoi(n) > 1)
        throw Error(std::string("this ssc was built without MPI (SSC_WITH_MPI=OFF or MPI not found), but ") + v +
                    " = " + n + ": it cannot train data-parallel; rebuild with MPI or run one process");
#endif
    return c;
  }();
  return comm;
}

#if SSC_HAVE_MPI
namespace {

// All-gathers every process's values and sums them in rank order in double:
// the same bits on every process, whatever MPI's reduction algorithm.
template <class T>
void gather_sum(T* v, size_t n, MPI_Datatype type, int size) {
  const size_t chunk = gather_chunk(size);
  std::vector<T> all(std::min(n, chunk) * size_t(size));
  for (size_t off = 0; off < n; off += chunk) {
    const size_t cnt = std::min(chunk, n - off);
    MPI_Allgather(v + off, int(cnt), type, all.data(), int(cnt), type, MPI_COMM_WORLD);
    for (size_t i = 0; i < cnt; ++i) {
      double s = 0;
      for (int r = 0; r < size; ++r) s += double(all[size_t(r) * cnt + i]);
      v[off + i] = T(s);
    }
  }
}

}  // namespace
#endif

void Comm::allreduce_sum(double* v, size_t n) const {
#if SSC_HAVE_MPI
  if (size_ > 1 && n > 0) gather_sum(v, n, MPI_DOUBLE, size_);
#else
  (void)v;
  (void)n;
#endif
}

void Comm::allreduce_sum(float* v, size_t n) const {
#if SSC_HAVE_MPI
  if (size_ > 1 && n > 0) gather_sum(v, n, MPI_FLOAT, size_);
#else
  (void)v;
  (void)n;
#endif
}

void Comm::broadcast(std::vector<uint8_t>& data, int root) const {
  if (size_ < 2) return;
#if SSC_HAVE_MPI
  uint64_t n = data.size();
  MPI_Bcast(&n, 1, MPI_UINT64_T, root, MPI_COMM_WORLD);
  data.resize(size_t(n));
  const size_t chunk = size_t(1) << 30;
  for (size_t off = 0; off < n; off += chunk)
    MPI_Bcast(data.data() + off, int(std::min<size_t>(chunk, size_t(n) - off)), MPI_BYTE, root, MPI_COMM_WORLD);
#else
  (void)data;
  (void)root;
#endif
}

void Comm::broadcast(std::string& s, int root) const {
  if (size_ < 2) return;
  std::vector<uint8_t> bytes(s.begin(), s.end());
  broadcast(bytes, root);
  s.assign(bytes.begin(), bytes.end());
}

void Comm::barrier() const {
#if SSC_HAVE_MPI
  if (size_ > 1) MPI_Barrier(MPI_COMM_WORLD);
#endif
}

void Comm::abort(const std::string& message) const {
  std::fprintf(stderr, "ssc: %s\n", message.c_str());
  std::fflush(stderr);
#if SSC_HAVE_MPI
  if (mpi_) MPI_Abort(MPI_COMM_WORLD, 1);
#endif
  std::_Exit(1);
}

// ---- synchronised batch norm ----------------------------------------------------

namespace {

// Per-channel sums of f(sample, row, partial) over n and rows, in double, in
// fixed chunks (reduction_chunk_rows) summed in a fixed order: the same for
// any thread count.
template <class F>
std::vector<double> local_channel_sums(int n, int64_t rows, int width, int threads, F&& f) {
  const int64_t chunk = reduction_chunk_rows(rows), chunks = (rows + chunk - 1) / chunk, items = n * chunks;
  std::vector<double> partial(size_t(items) * size_t(width), 0.0);
#pragma omp parallel for schedule(static) num_threads(std::max(threads, 1)) if (threads > 1 && items > 1)
  for (int64_t item = 0; item < items; ++item) {
    const int s = int(item / chunks);
    const int64_t r0 = (item % chunks) * chunk, r1 = std::min(rows, r0 + chunk);
    double* p = partial.data() + size_t(item) * size_t(width);
    for (int64_t r = r0; r < r1; ++r) f(s, r, p);
  }
  std::vector<double> out(size_t(width), 0.0);
  for (int64_t it = 0; it < items; ++it)
    for (int c = 0; c < width; ++c) out[size_t(c)] += partial[size_t(it) * size_t(width) + size_t(c)];
  return out;
}

}  // namespace

template <class T>
void sync_batchnorm_forward(const Batch<T>& in, const T* gamma, const T* beta, double eps, Batch<T>& out,
                            std::vector<double>& mean, std::vector<double>& invstd,
                            std::vector<double>& var_unbiased, double& count, const Reducer& reduce, int threads) {
  const int C = in.c;
  // Pass 1: sums and the count (appended), reduced over the processes.
  std::vector<double> sum = local_channel_sums(in.n, in.rows, C, threads, [&](int s, int64_t r, double* p) {
    const T* x = in.sample(s) + r * C;
    for (int c = 0; c < C; ++c) p[c] += double(x[c]);
  });
  sum.push_back(double(in.n) * double(in.rows));
  reduce(sum.data(), sum.size());
  const double M = sum[size_t(C)];
  count = M;
  mean.resize(size_t(C));
  for (int c = 0; c < C; ++c) mean[size_t(c)] = sum[size_t(c)] / M;
  // Pass 2: squared deviations from the global mean (two passes, as the
  // single-process kernel, for the same accuracy).
  std::vector<double> sq = local_channel_sums(in.n, in.rows, C, threads, [&](int s, int64_t r, double* p) {
    const T* x = in.sample(s) + r * C;
    for (int c = 0; c < C; ++c) {
      const double d = double(x[c]) - mean[size_t(c)];
      p[c] += d * d;
    }
  });
  reduce(sq.data(), sq.size());
  invstd.resize(size_t(C));
  var_unbiased.resize(size_t(C));
  std::vector<T> a(static_cast<size_t>(C)), b(static_cast<size_t>(C));
  for (int c = 0; c < C; ++c) {
    const double var = sq[size_t(c)] / M;
    invstd[size_t(c)] = 1.0 / std::sqrt(var + eps);
    var_unbiased[size_t(c)] = M > 1 ? sq[size_t(c)] / (M - 1) : var;
    a[size_t(c)] = T(invstd[size_t(c)] * double(gamma[c]));
    b[size_t(c)] = T(double(beta[c]) - mean[size_t(c)] * invstd[size_t(c)] * double(gamma[c]));
  }
  affine_forward(in, a.data(), b.data(), out, threads);
}

template <class T>
void sync_batchnorm_backward(const Batch<T>& in, const Batch<T>& dout, const T* gamma,
                             const std::vector<double>& mean, const std::vector<double>& invstd, double count,
                             Batch<T>& din, T* dgamma, T* dbeta, const Reducer& reduce, int threads) {
  const int C = in.c;
  // [sum dy | sum dy * xhat] of this process's part of the batch.
  std::vector<double> sums = local_channel_sums(in.n, in.rows, 2 * C, threads, [&](int s, int64_t r, double* p) {
    const T* x = in.sample(s) + r * C;
    const T* dy = dout.sample(s) + r * C;
    for (int c = 0; c < C; ++c) {
      p[c] += double(dy[c]);
      p[C + c] += double(dy[c]) * (double(x[c]) - mean[size_t(c)]) * invstd[size_t(c)];
    }
  });
  // The parameter gradients stay this process's share: they are summed over
  // the processes with every other gradient after backward.
  for (int c = 0; c < C; ++c) {
    if (dbeta) dbeta[c] = T(sums[size_t(c)]);
    if (dgamma) dgamma[c] = T(sums[size_t(C + c)]);
  }
  reduce(sums.data(), sums.size());
  // dx = gamma * invstd * (dy - sum(dy)/M - xhat * sum(dy*xhat)/M), global sums and M.
  std::vector<double> k(static_cast<size_t>(C)), mdy(static_cast<size_t>(C)), mdyx(static_cast<size_t>(C));
  for (int c = 0; c < C; ++c) {
    k[size_t(c)] = double(gamma[c]) * invstd[size_t(c)];
    mdy[size_t(c)] = sums[size_t(c)] / count;
    mdyx[size_t(c)] = sums[size_t(C + c)] / count;
  }
  const int64_t total = int64_t(in.n) * in.rows, tiles = (total + kTrainTileRows - 1) / kTrainTileRows;
#pragma omp parallel for schedule(static) num_threads(std::max(threads, 1)) if (threads > 1 && tiles > 1)
  for (int64_t t = 0; t < tiles; ++t) {
    const int64_t r0 = t * kTrainTileRows, r1 = std::min(total, r0 + kTrainTileRows);
    for (int64_t r = r0; r < r1; ++r) {
      const T* x = in.v.data() + r * C;
      const T* dy = dout.v.data() + r * C;
      T* dx = din.v.data() + r * C;
      for (int c = 0; c < C; ++c) {
        const double xhat = (double(x[c]) - mean[size_t(c)]) * invstd[size_t(c)];
        dx[c] = T(k[size_t(c)] * (double(dy[c]) - mdy[size_t(c)] - xhat * mdyx[size_t(c)]));
      }
    }
  }
}

#define SSC_SYNC_BN(T)                                                                                       \
  template void sync_batchnorm_forward<T>(const Batch<T>&, const T*, const T*, double, Batch<T>&,            \
                                          std::vector<double>&, std::vector<double>&, std::vector<double>&, \
                                          double&, const Reducer&, int);                                     \
  template void sync_batchnorm_backward<T>(const Batch<T>&, const Batch<T>&, const T*,                       \
                                           const std::vector<double>&, const std::vector<double>&, double,   \
                                           Batch<T>&, T*, T*, const Reducer&, int);
SSC_SYNC_BN(float)
SSC_SYNC_BN(double)

}  // namespace ssc::train::dist
