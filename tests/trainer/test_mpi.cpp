// Data-parallel training (trainer/src/dist.{h,cpp}, docs/training.md):
//  * synchronised batch norm on two halves of a batch, reduced between two
//    emulated processes (threads), equals batch norm on the whole batch;
//  * with MPI built in: `mpirun -np 2 ssc train` on loopback ends with the same
//    frozen model and the same losses as one process with the same global
//    batch, resumes bit-identically, and an error on one process ends the whole run.
#include <doctest/doctest.h>

#include <barrier>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <thread>

#include "dist.h"
#include "ssc/formats/error.h"
#include "ssc/formats/sscm.h"
#include "test_support.h"

namespace fs = std::filesystem;
using ssc::train::Batch;

namespace {

// Two emulated processes: each thread passes its partial sums, both get the
// sum in rank order (as Comm::allreduce_sum).
struct TwoProcessReducer {
  std::barrier<> sync{2};
  std::vector<double> slot[2];
  ssc::train::dist::Reducer for_rank(int rank) {
    return [this, rank](double* v, size_t n) {
      slot[rank].assign(v, v + n);
      sync.arrive_and_wait();
      for (size_t i = 0; i < n; ++i) v[i] = slot[0][i] + slot[1][i];
      sync.arrive_and_wait();
    };
  }
};

template <class T>
Batch<T> random_batch(int n, int64_t rows, int c, uint64_t seed, double offset) {
  Batch<T> b(n, rows, c);
  uint64_t s = seed;
  for (auto& v : b.v) {
    s = s * 6364136223846793005ull + 1442695040888963407ull;
    v = T(double(s >> 11) / double(1ull << 53) * 4.0 - 2.0 + offset);
  }
  return b;
}

template <class T>
Batch<T> part(const Batch<T>& b, int s0, int count) {
  Batch<T> p(count, b.rows, b.c);
  std::copy(b.sample(s0), b.sample(s0) + p.v.size(), p.v.begin());
  return p;
}

}  // namespace

TEST_CASE("synchronised_batch_norm_over_two_half_batches_equals_batch_norm_over_the_whole_batch") {
  using T = double;
  const int n = 4, C = 5;
  const int64_t rows = 300;
  const double eps = 1e-5;
  const Batch<T> x = random_batch<T>(n, rows, C, 7, 0.7);
  const Batch<T> dy = random_batch<T>(n, rows, C, 11, 0.1);
  std::vector<T> gamma = {1.0, 0.5, -1.5, 2.0, 0.25}, beta = {0.0, 0.1, -0.2, 0.3, 1.0};

  // The whole batch, one process.
  Batch<T> y(n, rows, C), dx(n, rows, C);
  std::vector<double> mean, invstd, var_unbiased;
  ssc::train::batchnorm_train_forward(x, gamma.data(), beta.data(), eps, y, mean, invstd, var_unbiased, 2);
  std::vector<T> dgamma(C), dbeta(C);
  ssc::train::batchnorm_train_backward(x, dy, gamma.data(), mean, invstd, dx, dgamma.data(), dbeta.data(), 2);

  // Samples 0 and 1..3 on two emulated processes (an uneven split, as the
  // last batch of an epoch may be).
  const int split[3] = {0, 1, 4};
  TwoProcessReducer red;
  Batch<T> yp[2], dxp[2];
  std::vector<double> mp[2], ip[2], vp[2];
  std::vector<T> dgp[2] = {std::vector<T>(C), std::vector<T>(C)}, dbp[2] = {std::vector<T>(C), std::vector<T>(C)};
  double count[2] = {0, 0};
  auto run = [&](int r) {
    const int s0 = split[r], cnt = split[r + 1] - split[r];
    const Batch<T> xr = part(x, s0, cnt), dyr = part(dy, s0, cnt);
    yp[r] = Batch<T>(cnt, rows, C);
    dxp[r] = Batch<T>(cnt, rows, C);
    ssc::train::dist::sync_batchnorm_forward(xr, gamma.data(), beta.data(), eps, yp[r], mp[r], ip[r], vp[r], count[r],
                                             red.for_rank(r), 1);
    ssc::train::dist::sync_batchnorm_backward(xr, dyr, gamma.data(), mp[r], ip[r], count[r], dxp[r], dgp[r].data(),
                                              dbp[r].data(), red.for_rank(r), 1);
  };
  std::thread other(run, 1);
  run(0);
  other.join();

  CHECK(count[0] == double(n * rows));
  CHECK(count[1] == double(n * rows));
  for (int c = 0; c < C; ++c) {
    for (int r = 0; r < 2; ++r) {
      CHECK(mp[r][size_t(c)] == doctest::Approx(mean[size_t(c)]).epsilon(1e-12));
      CHECK(ip[r][size_t(c)] == doctest::Approx(invstd[size_t(c)]).epsilon(1e-12));
      CHECK(vp[r][size_t(c)] == doctest::Approx(var_unbiased[size_t(c)]).epsilon(1e-12));
    }
    // Parameter gradients are per-process shares that add up to the whole.
    CHECK(dgp[0][size_t(c)] + dgp[1][size_t(c)] == doctest::Approx(dgamma[size_t(c)]).epsilon(1e-12));
    CHECK(dbp[0][size_t(c)] + dbp[1][size_t(c)] == doctest::Approx(dbeta[size_t(c)]).epsilon(1e-12));
  }
  double max_dy = 0, max_dx = 0;
  for (int r = 0; r < 2; ++r)
    for (size_t e = 0; e < yp[r].v.size(); ++e) {
      const size_t whole = size_t(split[r]) * size_t(rows) * C + e;
      max_dy = std::max(max_dy, std::abs(yp[r].v[e] - y.v[whole]));
      max_dx = std::max(max_dx, std::abs(dxp[r].v[e] - dx.v[whole]));
    }
  CHECK(max_dy < 1e-12);
  CHECK(max_dx < 1e-12);

  // Per-half statistics (what unsynchronised batch norm would use) differ:
  // the test can tell the two apart.
  Batch<T> y_local(1, rows, C);
  std::vector<double> m1, i1, v1;
  ssc::train::batchnorm_train_forward(part(x, 0, 1), gamma.data(), beta.data(), eps, y_local, m1, i1, v1, 1);
  double local_diff = 0;
  for (size_t e = 0; e < y_local.v.size(); ++e) local_diff = std::max(local_diff, std::abs(y_local.v[e] - y.v[e]));
  CHECK(local_diff > 1e-3);
}

#ifdef SSC_TEST_MPIEXEC

namespace {

using ssc::test::run_shell;
using ssc::test::run_ssc;

const std::string& mpi_data() {
  static const std::string dir = [] {
    const std::string d = ssc::test::temp_dir("mpi_data");
    const auto r = run_ssc({"synth", "--out", d, "--count", "2", "--seed", "21", "--style", "nyucad"});
    REQUIRE_MESSAGE(r.exit_code == 0, r.err);
    return d;
  }();
  return dir;
}

// Two scenes, batch 2: one step per epoch. With `validate`, the same scenes
// are validated (sharded over the processes) after the last epoch.
std::vector<std::string> train_args(const std::string& out, const std::string& ckpt, int threads,
                                    bool validate = false) {
  std::vector<std::string> a = {"train", "--arch", "realtime", "--data", mpi_data(), "--epochs", "2", "--batch", "2",
                                "--lr", "0.05", "--lr-policy", "onecycle", "--out", out, "--checkpoint-dir", ckpt,
                                "--threads", std::to_string(threads), "--seed", "4", "--no-progress"};
  if (validate) a.insert(a.end(), {"--val", mpi_data(), "--val-every", "2"});
  return a;
}

// mpirun on loopback that also works as root inside a container without ssh:
// local launch only (plm isolated), TCP over lo between the processes (no
// shared-memory transport, whose single-copy mechanism containers often
// forbid), PMIx's hash store instead of its shared-memory one, no binding
// (the processes share the cores; each is given --threads 1). A run that
// hangs is ended by timeout (exit code 124) instead of blocking ctest.
std::string mpirun(int np, const std::vector<std::string>& args) {
  std::string s =
      "timeout 300 env OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_plm=isolated PMIX_MCA_gds=hash "
      "OMPI_MCA_rmaps_base_oversubscribe=1 OMPI_MCA_btl_base_warn_component_unused=0 ";
  s += std::string(SSC_TEST_MPIEXEC) + " -np " + std::to_string(np) +
       " --oversubscribe --bind-to none --mca btl self,tcp --mca btl_tcp_if_include lo --mca oob_tcp_if_include lo "
       "--mca memory ^patcher --mca mpi_yield_when_idle 1 " +
       std::string(SSC_BIN);
  for (const auto& a : args) s += " '" + a + "'";
  return s;
}

// Columns of a train.csv by name.
std::map<std::string, std::vector<std::string>> read_csv(const std::string& path) {
  std::ifstream f(path);
  REQUIRE_MESSAGE(f.good(), path);
  std::string line;
  std::getline(f, line);
  std::vector<std::string> names;
  std::stringstream hs(line);
  for (std::string c; std::getline(hs, c, ',');) names.push_back(c);
  std::map<std::string, std::vector<std::string>> cols;
  while (std::getline(f, line)) {
    std::stringstream ls(line + ",");  // a trailing empty field survives
    size_t i = 0;
    for (std::string v; std::getline(ls, v, ',') && i < names.size(); ++i) cols[names[i]].push_back(v);
  }
  return cols;
}

}  // namespace

TEST_CASE("mpi_two_processes_train_the_same_model_as_one_process_with_the_same_global_batch_and_resume_bit_identically") {
  const std::string dir = ssc::test::temp_dir("mpi_equal");
  const auto one = run_ssc(train_args(dir + "/one.sscm", dir + "/c1", 2, true));
  REQUIRE_MESSAGE(one.exit_code == 0, one.err);
  const auto two = run_shell(mpirun(2, train_args(dir + "/two.sscm", dir + "/c2", 1, true)));
  REQUIRE_MESSAGE(two.exit_code == 0, two.out << two.err);
  // Rank 0 alone reports.
  CHECK(two.out.find("steps 2/2") != std::string::npos);
  CHECK(two.out.find("steps 2/2") == two.out.rfind("steps 2/2"));

  // Every tensor of the frozen models, through the format reader. Tolerance:
  // the two runs add the same float32 terms in another order (per-process
  // partial sums of batch-norm statistics, weight gradients and losses), about
  // 1e-7 relative per reduction; over 2 SGD steps and batch-norm folding
  // (division by the batch standard deviation) the measured maximum was 1.4e-7
  // of a tensor's largest magnitude (docs/training.md), so 1e-4 leaves a wide
  // margin for other machines. (Batch statistics of part of a batch differ by
  // more than 1e-3, test above; an experimental build with unsynchronised batch
  // norm did not even get this far: the processes' running statistics differ
  // and the weight check stops the run at its first checkpoint.)
  const ssc::SscmModel a = ssc::read_sscm(dir + "/one.sscm"), b = ssc::read_sscm(dir + "/two.sscm");
  REQUIRE(a.weights.size() == b.weights.size());
  double worst = 0;
  std::string worst_name;
  for (const auto& [name, ta] : a.weights) {
    REQUIRE(b.weights.count(name) == 1);
    const auto& tb = b.weights.at(name);
    REQUIRE(ta.shape == tb.shape);
    double scale = 0, diff = 0;
    for (size_t i = 0; i < ta.values.size(); ++i) {
      scale = std::max(scale, double(std::abs(ta.values[i])));
      diff = std::max(diff, double(std::abs(ta.values[i] - tb.values[i])));
    }
    const double rel = scale > 0 ? diff / scale : diff;
    if (rel > worst) worst = rel, worst_name = name;
  }
  MESSAGE("largest difference relative to the tensor's magnitude: " << worst << " (" << worst_name << ")");
  CHECK(worst < 1e-4);

  // The logged losses (global-batch losses on every row) and validation mIoU.
  auto la = read_csv(dir + "/c1/train.csv"), lb = read_csv(dir + "/c2/train.csv");
  REQUIRE(la["step"].size() == 2);
  REQUIRE(lb["step"].size() == 2);
  REQUIRE_FALSE(la["val_miou"].back().empty());
  for (const auto& [col, va] : la) {
    if (!(col.starts_with("loss") || col == "val_miou")) continue;
    REQUIRE(lb.count(col) == 1);
    for (size_t i = 0; i < va.size(); ++i) {
      if (va[i].empty()) {
        CHECK(lb[col][i].empty());
        continue;
      }
      const double x = std::stod(va[i]), y = std::stod(lb[col][i]);
      CHECK_MESSAGE(std::abs(x - y) <= 1e-5 * std::max(1.0, std::abs(x)), col << " step " << i + 1 << ": " << x
                                                                                << " vs " << y);
    }
  }

  // Stopped after the first step, then resumed (both under mpirun): the same
  // bytes as the uninterrupted two-process run.
  // (Without validation, which does not change the weights: faster.)
  auto first = train_args(dir + "/three.sscm", dir + "/c3", 1);
  first.insert(first.end(), {"--stop-after", "1"});
  const auto stopped = run_shell(mpirun(2, first));
  REQUIRE_MESSAGE(stopped.exit_code == 0, stopped.out << stopped.err);
  CHECK_FALSE(fs::exists(dir + "/three.sscm"));
  auto rest = train_args(dir + "/three.sscm", dir + "/c3", 1);
  rest.push_back("--resume");
  const auto resumed = run_shell(mpirun(2, rest));
  REQUIRE_MESSAGE(resumed.exit_code == 0, resumed.out << resumed.err);
  CHECK(ssc::read_file(dir + "/two.sscm") == ssc::read_file(dir + "/three.sscm"));
}

TEST_CASE("mpi_error_on_one_process_ends_every_process_with_its_message") {
  const std::string dir = ssc::test::temp_dir("mpi_errors");
  // Rank 0 alone finds the existing checkpoint; rank 1 would wait for it in
  // the first collective forever if the run were not aborted.
  fs::create_directories(dir + "/ck");
  std::ofstream(dir + "/ck/checkpoint.bin") << "x";
  const auto r = run_shell(mpirun(2, train_args(dir + "/m.sscm", dir + "/ck", 1)));
  CHECK(r.exit_code != 0);
  CHECK(r.exit_code != 124);  // not ended by the timeout
  CHECK(r.err.find("a checkpoint exists already") != std::string::npos);
  CHECK_FALSE(fs::exists(dir + "/m.sscm"));

  // A batch that the processes cannot share evenly is refused on every process.
  auto odd = train_args(dir + "/m.sscm", dir + "/ck2", 1);
  odd[8] = "3";  // --batch
  const auto r2 = run_shell(mpirun(2, odd));
  CHECK(r2.exit_code != 0);
  CHECK(r2.exit_code != 124);
  CHECK(r2.err.find("multiple of the 2 processes") != std::string::npos);
}

#endif  // SSC_TEST_MPIEXEC
