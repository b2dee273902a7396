// Loads a .sscm model, runs it from two threads on a synthetic F-TSDF (a floor
// slab seen from above) and prints the label histogram of each run.
#include <cstdio>
#include <thread>
#include <vector>

#include "ssc/engine.h"
#include "ssc/formats/error.h"

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: %s MODEL.sscm\n", argv[0]);
    return 2;
  }
  try {
    const ssc::Model model = ssc::Model::load(argv[1]);
    const ssc::GridDims g = model.info().input_grid;
    std::vector<float> tsdf(size_t(g.count()), 0.001f);
    for (int z = 0; z < g.z; ++z)
      for (int x = 0; x < g.x; ++x) tsdf[size_t(g.index(x, g.y / 10, z))] = 1.0f;  // surface voxels
    std::vector<std::vector<long>> hist(2);
    std::vector<std::thread> threads;
    for (int t = 0; t < 2; ++t)
      threads.emplace_back([&, t] {
        ssc::Workspace ws;  // one per thread
        ssc::RunOptions o;
        o.threads = 1;
        model.run(tsdf, {g.z, g.y, g.x}, ws, o);
        hist[size_t(t)].assign(256, 0);
        for (uint8_t l : ws.labels().data) ++hist[size_t(t)][l];
      });
    for (auto& th : threads) th.join();
    std::printf("%s: %s, input %dx%dx%d\n", argv[1], model.info().arch.c_str(), g.x, g.y, g.z);
    for (int c = 0; c < 256; ++c)
      if (hist[0][size_t(c)]) std::printf("class %d: %ld voxels%s\n", c, hist[0][size_t(c)], hist[0] == hist[1] ? "" : " (threads differ!)");
    return hist[0] == hist[1] ? 0 : 1;
  } catch (const ssc::Error& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 1;
  }
}
