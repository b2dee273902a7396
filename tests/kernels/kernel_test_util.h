// Helpers shared by the kernel tests (test_conv_kernels.cpp, test_grid_conv_kernels.cpp).
#pragma once
#include <doctest/doctest.h>

#include <cstdio>
#include <cstdlib>
#include <memory>
#include <string>
#include <vector>

#include <unistd.h>

#include "kernels/conv_dispatch.h"
#include "kernels/cpu_features.h"

namespace ssc::engine::test {

// Every ISA this CPU can run. conv_kernel() dispatches to the fast kernel
// unless SSC_ISA=portable, so the portable path is tested only in such a
// process (run_self_with_portable_isa), where the fast ISAs, already tested
// by the parent, are left out to keep the child short.
inline std::vector<Isa> kernel_isas() {
  if (conv_kernel_fast() == nullptr) return {Isa::portable};
  std::vector<Isa> v;
  for (Isa i : {Isa::avx512, Isa::avx2})
    if (isa_supported(i)) v.push_back(i);
  return v;
}

struct AlignedFloats {
  std::unique_ptr<float, decltype(&std::free)> p{nullptr, &std::free};
  explicit AlignedFloats(size_t n) {
    const size_t bytes = ((n * sizeof(float) + 63) / 64) * 64;
    p.reset(static_cast<float*>(std::aligned_alloc(64, bytes ? bytes : 64)));
  }
  float* get() const { return p.get(); }
};

// Re-runs this test binary with SSC_ISA=`isa` on the test cases matching
// `filter` (doctest -tc) and checks that they pass.
inline void run_self_with_isa(const std::string& isa, const std::string& filter) {
  const std::string cmd =
      "SSC_ISA=" + isa + " /proc/" + std::to_string(::getpid()) + "/exe -tc='" + filter + "' 2>&1";
  std::string out;
  FILE* p = popen(cmd.c_str(), "r");
  REQUIRE(p != nullptr);
  char buf[4096];
  size_t n;
  while ((n = fread(buf, 1, sizeof buf, p)) > 0) out.append(buf, n);
  const int status = pclose(p);
  INFO(out);
  CHECK(status == 0);
  CHECK(out.find("Status: SUCCESS") != std::string::npos);
}

inline void run_self_with_portable_isa(const std::string& filter) { run_self_with_isa("portable", filter); }

}  // namespace ssc::engine::test
