// RunOptions::skip_far_field: voxels the F-TSDF's exact far field fixes are
// written as constants instead of computed. On a real F-TSDF (the NYU frame
// at 96x48x96) every architecture gives bitwise the same outputs and labels
// with and without it, in dense and frustum, fp32 and bf16, on 1 and 2
// threads, and the models really compute fewer voxels. Below that,
// the analysis itself: the phase bits against erosion by definition for every
// geometry, on 1 and 2 threads, the runs against their contract, and values
// sharing their input's planes.
#include <doctest/doctest.h>

#include <algorithm>
#include <cstring>
#include <map>
#include <random>
#include <span>

#include "engine_test_util.h"
#include "graph/compiled.h"
#include "graph/far_field.h"
#include "models_common.h"
#include "ssc/engine.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/tsdf.h"
#include "ssc/models.h"
#include "test_support.h"

using namespace ssc;

namespace {

// One run of m on x (grid d), the far field skipped or computed.
void run_far_field(const Model& m, std::span<const float> x, GridDims d, Policy policy, const LabelVolume& region,
                   Precision pr, int threads, bool skip, Workspace& ws, RunProfile& prof) {
  RunOptions o;
  o.policy = policy;
  o.region = policy == Policy::frustum ? &region : nullptr;
  o.precision = pr;
  o.threads = threads;
  o.skip_far_field = skip;
  o.profile = &prof;
  m.run(x, {d.z, d.y, d.x}, ws, o);
}

int64_t rows_computed(const RunProfile& p) {
  int64_t rows = 0;
  for (const auto& l : p.layers) rows += l.rows_active;
  return rows;
}

}  // namespace

TEST_CASE("skipping_the_far_field_changes_no_output_bit_on_any_architecture") {
  const auto dir = test::nyu_sample_dir();
  if (!dir) return;
  const SceneBin scene = read_scene_bin(*dir + "/NYU0001_0000.bin");
  const DepthImage depth = read_depth(*dir + "/NYU0001_0000.png");
  TsdfOptions to;
  to.dims = GridDims{96, 48, 96};
  to.voxel_size = 0.05f;
  to.truncation_voxels = 5;
  const TsdfResult t = compute_tsdf(depth, Intrinsics{}, scene.pose, scene.origin, to);
  int64_t far = 0;
  for (float v : t.tsdf.data) far += v == 0.001f || v == -0.001f;
  REQUIRE(far > int64_t(t.tsdf.data.size()) / 2);  // the input really has a far field
  const GridDims d = to.dims;
  std::vector<Precision> precisions = {Precision::fp32};
  if (bf16_supported()) precisions.push_back(Precision::bf16);
  uint32_t seed = 40;
  for (const std::string& arch : model_architectures()) {
    CAPTURE(arch);
    const ModelSpec spec = build_model(arch);
    ModelInfo info;
    info.taxonomy = Taxonomy::default_taxonomy();
    const Model m = Model::compile(spec.graph, test::random_weights(spec.graph, ++seed), info);
    const GridDims od = m.output_grid(d);
    LabelVolume region(od, 0);  // a wedge, as a camera frustum gives
    for (int z = 0; z < od.z; ++z)
      for (int y = 0; y < od.y; ++y)
        for (int x = 0; x < od.x; ++x) region.at(x, y, z) = x <= z + 2;
    for (Precision pr : precisions)
      for (Policy policy : {Policy::dense, Policy::frustum}) {
        CAPTURE(precision_name(pr));
        CAPTURE(policy_name(policy));
        // Everything computed on 2 threads, then the far field skipped on 2 and on 1.
        RunProfile prof[3];
        Workspace ws[3];
        for (int k = 0; k < 3; ++k)
          run_far_field(m, t.tsdf.data, d, policy, region, pr, k < 2 ? 2 : 1, k > 0, ws[k], prof[k]);
        for (int k = 1; k < 3; ++k) {
          for (const std::string& role : m.output_roles()) {
            CAPTURE(role);
            CAPTURE(k);
            const auto a = ws[0].output(role).values, b = ws[k].output(role).values;
            REQUIRE(a.size() == b.size());
            CHECK(std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0);
          }
          CHECK(ws[0].labels().data == ws[k].labels().data);
        }
        CHECK(rows_computed(prof[1]) < rows_computed(prof[0]));
      }
  }
}

namespace {

using engine::CNode;
using engine::CompiledModel;
using engine::FarField;
using engine::FarFieldCalls;
using engine::MapGeometry;
using engine::PhaseBits;
using engine::RowRanges;

// An F-TSDF-like input: blocks of 40x12x12 voxels cycle through the + field
// (phase 1), the - field (phase 2) and values to compute (phase 0, random),
// with rare single voxels to compute inside the constant blocks.
struct PhasedInput {
  std::vector<float> values;
  std::vector<uint8_t> phase;
};

PhasedInput phased_input(GridDims d, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-1.f, 1.f);
  PhasedInput in{std::vector<float>(size_t(d.count())), std::vector<uint8_t>(size_t(d.count()))};
  for (int z = 0; z < d.z; ++z)
    for (int y = 0; y < d.y; ++y)
      for (int x = 0; x < d.x; ++x) {
        const size_t e = size_t(d.index(x, y, z));
        const uint8_t p = rng() % 5000 == 0 ? 0 : uint8_t((x / 40 + y / 12 + z / 12) % 3);
        in.phase[e] = p;
        in.values[e] = p == 1 ? 0.001f : p == 2 ? -0.001f : 0.5f * u(rng) + 0.01f;
      }
  return in;
}

// By definition: phase p where every tap is inside the grid and has phase p.
std::vector<uint8_t> eroded(const std::vector<uint8_t>& in, GridDims id, const MapGeometry& g, GridDims od) {
  std::vector<uint8_t> out(size_t(od.count()));
  for (int z = 0; z < od.z; ++z)
    for (int y = 0; y < od.y; ++y)
      for (int x = 0; x < od.x; ++x) {
        int p = -1;
        for (int kz = 0; kz < g.kernel && p; ++kz)
          for (int ky = 0; ky < g.kernel && p; ++ky)
            for (int kx = 0; kx < g.kernel && p; ++kx) {
              const int ix = x * g.stride - g.padding + kx * g.dilation, iy = y * g.stride - g.padding + ky * g.dilation,
                        iz = z * g.stride - g.padding + kz * g.dilation;
              const int v = id.contains(ix, iy, iz) ? in[size_t(id.index(ix, iy, iz))] : 0;
              p = p < 0 || p == v ? v : 0;
            }
        out[size_t(od.index(x, y, z))] = uint8_t(p);
      }
  return out;
}

// 0, 1, 2, or 3 when both planes claim the voxel.
int phase_at(const PhaseBits& ph, int64_t e) {
  const int64_t line = e / ph.dims.x, x = e % ph.dims.x;
  int v = 0;
  for (int p = 1; p <= 2; ++p) v |= int(ph.row(line, p)[x / 64] >> (x % 64) & 1) << (p - 1);
  return v;
}

// What the executor tells the analysis about the real calls.
FarFieldCalls far_field_calls(const CompiledModel& m, GridDims input) {
  FarFieldCalls c;
  c.dims = engine::infer_dims(m, input);
  c.in_stride.assign(m.values.size(), 0);
  c.identity.assign(m.values.size(), 0);
  for (size_t i = 0; i < m.values.size(); ++i) {
    const CNode& n = m.values[i];
    if (n.op != engine::OpKind::conv) continue;
    c.in_stride[i] = m.values[size_t(n.inputs[0])].channels;
    c.identity[i] = n.geom.kernel == 1 && n.geom.stride == 1 && n.geom.padding == 0;
  }
  return c;
}

size_t value_named(const CompiledModel& m, const std::string& name) {
  for (size_t i = 0; i < m.values.size(); ++i)
    if (m.values[i].name == name) return i;
  FAIL("no value " << name);
  return 0;
}

// Conv and pool geometries of every kind the graphs allow (kernels 1 to 7,
// strides 1 to 4, dilations, no to "same" padding), each reading the input.
GraphDef geometry_graph() {
  models::GraphBuilder b("tsdf", 1);
  const std::vector<std::pair<std::string, models::ConvArgs>> convs = {
      {"k3", {.kernel = 3}},
      {"k7s2", {.kernel = 7, .stride = 2, .padding = 3}},
      {"k3d2", {.kernel = 3, .dilation = 2}},
      {"k3d3_valid", {.kernel = 3, .dilation = 3, .padding = 0}},
      {"k5s2p1", {.kernel = 5, .stride = 2, .padding = 1}},
      {"k1s2", {.kernel = 1, .stride = 2}},
      {"k1", {.kernel = 1}},
  };
  for (const auto& [name, a] : convs) b.output(name, b.conv(name, "tsdf", 1, a));
  // Pools (kernel, stride); the builder makes 2/2 ones, the rest set below.
  const std::map<std::string, std::pair<int64_t, int64_t>> pools = {
      {"pool2s2", {2, 2}}, {"pool3s3", {3, 3}}, {"pool4s1", {4, 1}}, {"pool2s4", {2, 4}}};
  for (const auto& [name, ks] : pools) b.output(name, b.maxpool(name, "tsdf"));
  GraphDef g = b.finish();
  for (GraphNode& n : g.nodes)
    if (auto it = pools.find(n.name); it != pools.end())
      n.attrs = {{"kernel", it->second.first}, {"stride", it->second.second}};
  return g;
}

}  // namespace

TEST_CASE("far_field_phases_are_the_erosion_of_the_input_phases_for_every_geometry") {
  const GridDims d{130, 36, 36};  // two and a bit 64-voxel words along x
  const PhasedInput in = phased_input(d, 7);
  const GraphDef g = geometry_graph();
  const auto m = engine::compile_graph(g, test::random_weights(g, 3), {});
  const FarFieldCalls calls = far_field_calls(*m, d);
  FarField ff;
  engine::analyse_far_field(*m, calls, in.values.data(), ff, 1);
  for (size_t i = 1; i < m->values.size(); ++i) {
    const CNode& n = m->values[i];
    CAPTURE(n.name);
    REQUIRE(ff.active[i]);
    const GridDims od = calls.dims[i];
    const PhaseBits& ph = ff.phases(i);
    REQUIRE(ph.dims == od);
    const std::vector<uint8_t> want = eroded(in.phase, d, n.geom, od);
    int64_t wrong = 0, tail = 0;
    for (int64_t e = 0; e < od.count(); ++e) wrong += phase_at(ph, e) != want[size_t(e)];
    for (int64_t l = 0; l < int64_t(od.y) * od.z; ++l)
      for (int p = 1; p <= 2; ++p)
        tail += od.x % 64 && ph.row(l, p)[ph.words - 1] >> (od.x % 64);
    CHECK(wrong == 0);
    CHECK(tail == 0);  // bits past the line's end are phase 0
  }
  CHECK(ff.phase_owner[value_named(*m, "k1")] == 0);  // a 1x1 conv shares the input's planes
}

TEST_CASE("far_field_analysis_gives_the_same_phases_on_1_and_2_threads") {
  const GridDims d{250, 100, 200};  // big enough for the input's and the k3 and k7s2 passes to split over threads
  const PhasedInput in = phased_input(d, 8);
  const GraphDef g = geometry_graph();
  const auto m = engine::compile_graph(g, test::random_weights(g, 4), {});
  const FarFieldCalls calls = far_field_calls(*m, d);
  FarField ff[2];
  for (int t = 0; t < 2; ++t) engine::analyse_far_field(*m, calls, in.values.data(), ff[t], t + 1);
  CHECK(ff[0].active == ff[1].active);
  CHECK(ff[0].phase_owner == ff[1].phase_owner);
  for (size_t i = 0; i < m->values.size(); ++i) {
    CAPTURE(m->values[i].name);
    CHECK(ff[0].owned[i].bits == ff[1].owned[i].bits);
    CHECK(ff[0].constant[i] == ff[1].constant[i]);
  }
}

TEST_CASE("phase_ranges_compute_every_needed_phase_0_block_and_fill_only_constant_or_unneeded_voxels") {
  const GridDims d{130, 36, 36};
  const PhasedInput in = phased_input(d, 9);
  const GraphDef g = geometry_graph();
  const auto m = engine::compile_graph(g, test::random_weights(g, 5), {});
  const FarFieldCalls calls = far_field_calls(*m, d);
  FarField ff;
  engine::analyse_far_field(*m, calls, in.values.data(), ff, 1);
  for (const std::string name : {"k3", "k7s2", "pool3s3"}) {
    CAPTURE(name);
    const size_t v = value_named(*m, name);
    REQUIRE(ff.active[v]);
    const PhaseBits& ph = ff.phases(v);
    const GridDims od = ph.dims;
    // A wedge with any non-zero bytes as "needed" (not only 1).
    std::vector<uint8_t> wedge(size_t(od.count()));
    for (int64_t e = 0; e < od.count(); ++e) {
      const int64_t x = e % od.x, z = e / (int64_t(od.x) * od.y);
      wedge[size_t(e)] = x <= 3 * z + 5 ? uint8_t(1 + e % 255) : 0;
    }
    engine::LineBits wedge_bits;
    wedge_bits.from_bytes(od, wedge.data());
    for (const uint8_t* needed : {static_cast<const uint8_t*>(nullptr), static_cast<const uint8_t*>(wedge.data())}) {
      CAPTURE(needed != nullptr);
      std::shared_ptr<const RowRanges> compute;
      std::array<std::shared_ptr<const RowRanges>, 3> fill;
      engine::phase_ranges(ff, v, needed ? &wedge_bits : nullptr, 8, compute, fill);
      auto mask = [&](const RowRanges* r) {
        std::vector<uint8_t> out(size_t(od.count()));
        if (r)
          for (const auto& [b, e] : r->runs) std::fill(out.begin() + b, out.begin() + e, uint8_t(1));
        return out;
      };
      const std::vector<uint8_t> computed = mask(compute.get());
      int64_t wrong_compute = 0, missing_fill = 0, wrong_fill = 0;
      for (int64_t l = 0; l < int64_t(od.y) * od.z; ++l)
        for (int64_t b0 = 0; b0 < od.x; b0 += 8) {
          bool want = false;
          const int64_t b1 = std::min<int64_t>(od.x, b0 + 8);
          for (int64_t x = b0; x < b1; ++x) {
            const int64_t e = l * od.x + x;
            want = want || (phase_at(ph, e) == 0 && (!needed || needed[e]));
          }
          for (int64_t x = b0; x < b1; ++x) wrong_compute += computed[size_t(l * od.x + x)] != want;
        }
      for (int p = 1; p <= 2; ++p) {
        CAPTURE(p);
        const std::vector<uint8_t> filled = mask(fill[size_t(p)].get());
        for (int64_t e = 0; e < od.count(); ++e) {
          const bool need = !needed || needed[e];
          missing_fill += need && phase_at(ph, e) == p && !computed[size_t(e)] && !filled[size_t(e)];
          wrong_fill += filled[size_t(e)] && need && phase_at(ph, e) != p;
        }
        if (fill[size_t(p)]) CHECK(!fill[size_t(p)]->runs.empty());
      }
      CHECK(compute->rows > 0);
      CHECK(compute->rows < od.count());
      CHECK(wrong_compute == 0);
      CHECK(missing_fill == 0);
      CHECK(wrong_fill == 0);
    }
  }
}

TEST_CASE("values_whose_phases_are_their_inputs_share_its_planes_and_outputs_stay_bitwise_equal") {
  models::GraphBuilder b("tsdf", 1);
  const std::string x = b.conv("conv", "tsdf", 16, {.kernel = 3});
  const std::string a = b.batchnorm("bn", x);  // read twice below: an affine of its own
  const std::string r = b.relu("relu", a);     // a standalone relu (its input has two readers)
  const std::string s = b.add("sum", a, r, false);
  const std::string point = b.conv("point", s, 16, {.kernel = 1});
  const std::string res = b.add("res_add", b.conv("res", s, 16, {.kernel = 3}), x, true);  // a fused residual
  const std::string cat = b.concat("cat", {point, res});  // two differently eroded inputs
  b.output("fine", b.conv("head", b.maxpool("pool", cat), 12, {.kernel = 1}));
  const GraphDef g = b.finish();
  const WeightMap w = test::random_weights(g, 11);
  const GridDims d{130, 36, 60};  // 2^18 voxels or more: the executor skips far fields from there on
  const PhasedInput in = phased_input(d, 10);

  const auto cm = engine::compile_graph(g, w, {});
  FarField ff;
  engine::analyse_far_field(*cm, far_field_calls(*cm, d), in.values.data(), ff, 2);
  const size_t conv = value_named(*cm, "conv");
  for (const std::string name : {"bn", "relu", "sum", "point"}) {
    CAPTURE(name);
    const size_t v = value_named(*cm, name);
    REQUIRE(ff.active[v]);
    CHECK(&ff.phases(v) == &ff.phases(conv));
    CHECK(ff.owned[v].bits.empty());  // no copy
  }
  for (const std::string name : {"res", "cat"}) {
    CAPTURE(name);
    const size_t v = value_named(*cm, name);
    REQUIRE(ff.active[v]);
    CHECK(ff.phase_owner[v] == int(v));
  }

  ModelInfo info;
  info.taxonomy = Taxonomy::default_taxonomy();
  const Model m = Model::compile(g, w, info);
  const GridDims od = m.output_grid(d);
  LabelVolume region(od, 0);
  for (int z = 0; z < od.z; ++z)
    for (int y = 0; y < od.y; ++y)
      for (int x2 = 0; x2 < od.x; ++x2) region.at(x2, y, z) = x2 <= 2 * z + 3;
  std::vector<Precision> precisions = {Precision::fp32};
  if (bf16_supported()) precisions.push_back(Precision::bf16);
  for (Precision pr : precisions)
    for (Policy policy : {Policy::dense, Policy::frustum})
      for (int threads = 1; threads <= 2; ++threads) {
        CAPTURE(precision_name(pr));
        CAPTURE(policy_name(policy));
        CAPTURE(threads);
        RunProfile prof[2];
        Workspace ws[2];
        for (int skip = 0; skip < 2; ++skip)
          run_far_field(m, in.values, d, policy, region, pr, threads, skip, ws[skip], prof[skip]);
        const auto a0 = ws[0].output("fine").values, a1 = ws[1].output("fine").values;
        REQUIRE(a0.size() == a1.size());
        CHECK(std::memcmp(a0.data(), a1.data(), a0.size() * sizeof(float)) == 0);
        CHECK(ws[0].labels().data == ws[1].labels().data);
        CHECK(rows_computed(prof[1]) < rows_computed(prof[0]));
      }
  // Below 2^18 voxels (the Real-Time models' 60x36x60) everything is
  // computed: no analysis, the same rows as with the far field off.
  const GridDims small{130, 36, 36};
  const PhasedInput in_small = phased_input(small, 10);
  RunProfile ps[2];
  Workspace ws_small[2];
  for (int skip = 0; skip < 2; ++skip)
    run_far_field(m, in_small.values, small, Policy::dense, region, Precision::fp32, 2, skip, ws_small[skip], ps[skip]);
  CHECK(ps[1].far_field_s == 0.0);
  CHECK(rows_computed(ps[1]) == rows_computed(ps[0]));
}

// required_masks (bit masks, word operations) against
// required_masks_reference (byte masks, pass by pass, on 1 and 2 threads):
// the same masks and the same whole values, for every architecture (strided
// convs, deconvs, dilations, 1x1 layers, concats, residuals; lines of 60 and
// of 240 voxels) and regions of several shapes.
TEST_CASE("required_masks_on_bits_equal_the_byte_reference_for_every_architecture_and_thread_count") {
  for (const std::string& arch : model_architectures()) {
    CAPTURE(arch);
    ModelSpec spec = build_model(arch);
    WeightMap w = test::random_weights(spec.graph, 5);
    freeze_graph(spec.graph, w);
    const auto m = engine::compile_graph(spec.graph, w, {});
    const std::vector<GridDims> dims = engine::infer_dims(*m, spec.input_grid);
    const GridDims od = spec.output_grid;
    std::mt19937 rng(7);
    for (int shape = 0; shape < 4; ++shape) {
      CAPTURE(shape);
      LabelVolume region(od, 0);
      for (int z = 0; z < od.z; ++z)
        for (int y = 0; y < od.y; ++y)
          for (int x = 0; x < od.x; ++x) {
            uint8_t& r = region.at(x, y, z);
            if (shape == 0) r = x < z / 2 && y > 4;                      // a wedge
            if (shape == 1) r = (rng() % 97 == 0) ? uint8_t(1 + rng() % 255) : 0;  // scattered, any non-zero byte
            if (shape == 2) r = x == od.x - 1 || (x == 0 && y == 0);     // the grid's faces
            if (shape == 3) r = 0;                                       // nothing
          }
      for (double fraction : {0.9, 1.0}) {
        if (shape > 0 && fraction == 1.0) continue;  // the suite's time: one region with both
        CAPTURE(fraction);
        std::vector<engine::LineBits> bits;
        std::vector<char> full_bits;
        engine::required_masks(*m, dims, region, bits, full_bits, fraction);
        REQUIRE(bits.size() == m->values.size());
        int64_t partial = 0;
        for (int t = 1; t <= (shape == 0 ? 2 : 1); ++t) {
          CAPTURE(t);
          std::vector<std::vector<uint8_t>> ref;
          std::vector<char> full_ref;
          engine::required_masks_reference(*m, dims, region, ref, full_ref, fraction, t);
          CHECK(full_bits == full_ref);
          for (size_t i = 0; i < ref.size(); ++i) {
            CAPTURE(m->values[i].name);
            REQUIRE(bits[i].dims == dims[i]);
            std::vector<uint8_t> got(size_t(dims[i].count()));
            bits[i].to_bytes(got.data());
            CHECK(got == ref[i]);
            CHECK(bits[i].count() == int64_t(std::count(ref[i].begin(), ref[i].end(), uint8_t(1))));
            partial += !full_ref[i];
          }
        }
        if (shape < 3) CHECK(partial > 0);
      }
    }
  }
}
