// conv3d / deconv3d / maxpool3d against PyTorch's own, through the whole
// engine (graph compile, plan, kernels): inputs and outputs generated at test
// time by tests/engine/pytorch_golden_ops.py with /usr/bin/python3 + torch.
#include <doctest/doctest.h>

#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "engine_test_util.h"
#include "ssc/engine.h"
#include "ssc/formats/npy.h"
#include "test_support.h"

using namespace ssc;

namespace {

std::vector<float> load_f32(const std::string& path, std::vector<int64_t>* shape = nullptr) {
  const NpyArray a = read_npy(path);
  REQUIRE(a.dtype == DType::f32);
  if (shape) *shape = a.shape;
  std::vector<float> v(size_t(a.numel()));
  std::memcpy(v.data(), a.bytes.data(), a.bytes.size());
  return v;
}

}  // namespace

TEST_CASE("conv_deconv_and_maxpool_match_pytorch") {
  if (!test::have_torch()) {
    const char* ci = std::getenv("CI");
    if (ci && std::string(ci) == "true") FAIL("torch is missing under CI (/usr/bin/python3 -c 'import torch')");
    test::skip("torch not available for /usr/bin/python3");
    return;
  }
  const std::string dir = test::temp_dir("golden-ops");
  const auto r = test::run_shell(std::string(SSC_TEST_PYTHON) + " '" + test::source_dir() +
                                 "/tests/engine/pytorch_golden_ops.py' '" + dir + "'");
  REQUIRE_MESSAGE(r.exit_code == 0, r.err);
  std::ifstream cases(dir + "/cases.txt");
  std::string line;
  int count = 0;
  while (std::getline(cases, line)) {
    std::istringstream ls(line);
    std::string name, op;
    int64_t cin, cout, k, s, d, p, bias;
    ls >> name >> op >> cin >> cout >> k >> s >> d >> p >> bias;
    CAPTURE(name);
    std::vector<int64_t> xs, ys;
    const auto x = load_f32(dir + "/" + name + "_x.npy", &xs);
    const auto y = load_f32(dir + "/" + name + "_y.npy", &ys);
    GraphDef g;
    WeightMap w;
    g.inputs = {"x"};
    GraphNode n{"n", op, {"x"}, {}, {}};
    if (op == "maxpool3d") {
      // A graph input needs a conv to fix its channels: an identity 1x1 first.
      GraphNode id{"id", "conv3d", {"x"}, {{"cin", cin}, {"cout", cin}, {"kernel", int64_t(1)}, {"bias", int64_t(0)}}, {}};
      HostTensor eye;
      eye.shape = {cin, cin, 1, 1, 1};
      eye.values.assign(size_t(cin * cin), 0.f);
      for (int64_t c = 0; c < cin; ++c) eye.values[size_t(c * cin + c)] = 1.f;
      w["id.weight"] = eye;
      g.nodes.push_back(id);
      n.inputs = {"id"};
      n.attrs = {{"kernel", k}, {"stride", s}};
    } else {
      n.attrs = {{"cin", cin}, {"cout", cout}, {"kernel", k}, {"stride", s}, {"dilation", d}, {"padding", p}, {"bias", bias}};
      std::vector<int64_t> ws;
      HostTensor wt;
      wt.values = load_f32(dir + "/" + name + "_w.npy", &wt.shape);
      w["n.weight"] = wt;
      if (bias) {
        HostTensor bt;
        bt.values = load_f32(dir + "/" + name + "_b.npy", &bt.shape);
        w["n.bias"] = bt;
      }
    }
    g.nodes.push_back(n);
    g.outputs = {{"fine", "n"}};
    const Model m = Model::compile(g, w);
    Workspace wsp;
    RunOptions o;
    o.labels = false;
    m.run(x, xs, wsp, o);
    const OutputView out = wsp.output("fine");
    CHECK(std::vector<int64_t>(ys.begin() + 1, ys.end()) == out.shape);
    CHECK(test::rel_diff(std::vector<float>(out.values.begin(), out.values.end()), y) < 1e-5f);
    ++count;
  }
  CHECK(count == 7);
}
