// Execution plans and the run loop behind ssc::Model / ssc::Workspace.
//
// A plan is built once per (model, input grid, policy, region) and cached in
// the workspace: the active set of every value, the kernel maps (shared by
// every layer with the same sets and geometry), and a planned arena where
// every value has a fixed offset (values that are never alive together share
// memory; concat inputs are written straight into their slice of the concat).
// Steady-state runs allocate nothing.
#include <omp.h>

#include <time.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>

#include "graph/compiled.h"
#include "graph/far_field.h"
#include "graph/refine.h"
#include "kernels/cpu_features.h"
#include "ssc/formats/error.h"
#include "tensor/huge_alloc.h"
#include "tensor/ops.h"

namespace ssc::engine {

namespace {

struct AlignedFree {
  void operator()(float* p) const { std::free(p); }
};
using ArenaPtr = std::unique_ptr<float[], AlignedFree>;

ArenaPtr alloc_arena(size_t floats) {
  // From 8 MiB 2 MiB-aligned and advised to huge pages (first touch of fresh
  // pages is slow on these machines), cache-line aligned below: HugeAlloc.
  return ArenaPtr(HugeAlloc<float, (size_t(8) << 20)>().allocate(std::max<size_t>(floats, 16)));
}

using Clock = std::chrono::steady_clock;
double seconds(Clock::time_point t0, Clock::time_point t1) { return std::chrono::duration<double>(t1 - t0).count(); }
double cpu_seconds() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return double(ts.tv_sec) + 1e-9 * double(ts.tv_nsec);
}

// Plan-build timings, filled only when the run is profiled.
struct PlanTimes {
  double masks = 0, sets = 0, maps = 0, arena = 0, total = 0;
};

constexpr int64_t kAlignFloats = 16;
// Frustum: a value whose needed voxels are at least this fraction of its grid
// is computed whole (whole lines make whole micro-tiles; no runs to walk).
constexpr double kFullSetFraction = 0.9;
// Input grids below this many voxels compute their far field: the analysis
// (about 0.45 ms at 60x36x60) costs more than it saves there (Real-Time,
// frustum on the NYU frame and the built-in scenes, five rounds alternated:
// 10.0 / 9.7 ms computed against 11.1 / 10.3 ms skipped; CGS-Real-Time level).
// The 240x144x240 inputs of SSCNet and EdgeNet-D are 32x above it.
constexpr int64_t kFarFieldMinVoxels = int64_t(1) << 18;
int64_t align_up(int64_t x) { return (x + kAlignFloats - 1) / kAlignFloats * kAlignFloats; }
// Values streamed through a slab (RunOptions::stream_slabs, build_plan):
// from this size of the value, in chunks of about this many planes.
constexpr int64_t kStreamMinBytes = int64_t(16) << 20;
constexpr int kStreamChunkPlanes = 8;

}  // namespace

struct ValuePlan {
  GridDims dims;
  CoordSetPtr set;
  // Frustum: the rows to compute (runs of the needed voxels) when the value is
  // stored over its whole grid but needed only in part; nullptr = every row.
  std::shared_ptr<const RowRanges> ranges;
  int buffer = -1;       // owning buffer
  int64_t col = 0;       // channel offset inside the buffer's rows
  int64_t stride = 0;    // floats per row of the buffer
  bool in_concat = false;  // written into a concat's slice: the concat itself is a no-op
  // Streamed values (build_plan): in_slab = no buffer of its own, computed
  // chunk by chunk into the workspace's slab by a later value, which reads
  // the far-field runs kept for it in ws.kept_ranges[kept_slot]. A conv with
  // stream_from >= 0 computes that pre-activation; a pool with chain_conv >=
  // 0 computes that conv and its residual. Chunks of chunk_planes planes
  // (of the conv's grid).
  bool in_slab = false;
  int kept_slot = 0;
  int stream_from = -1, chain_conv = -1, chunk_planes = 0;
};

struct Buffer {
  int64_t floats = 0;
  int64_t offset = 0;
  int first = 0, last = 0;  // step range in which it is alive
};

struct Plan {
  uint64_t model_id = 0;
  GridDims input;
  Policy policy = Policy::dense;
  bool stream = true;  // RunOptions::stream_slabs
  std::vector<uint8_t> region;  // frustum key, with its grid
  GridDims region_dims{};
  std::vector<ValuePlan> values;
  std::vector<KernelMapPtr> maps;  // per value (conv/deconv/pool)
  std::vector<Buffer> buffers;
  int64_t arena_floats = 0;
  size_t scratch_floats = 0, scratch_table = 0;  // per thread
  int64_t slab_floats = 0;                       // the streamed values' slab (one at a time)
  KernelMapCache cache;
  // Profiling: seconds spent building each value's map at plan time (only
  // when the plan was built by a profiled run), and present entries of each
  // map (-1 = not counted yet; counted on the first profiled run).
  std::vector<double> map_build_s;
  std::vector<int64_t> present;
};

// Frustum planning scratch kept by the workspace from plan to plan.
struct MaskScratch {
  std::vector<LineBits> req;
  std::vector<char> full;
};

struct WorkspaceState {
  std::unique_ptr<Plan> plan;
  ArenaPtr arena;
  int64_t arena_floats = 0;
  // Per-run buffers a single-frame run touches once: on huge pages from 1 MiB
  // (ScratchAlloc; Real-Time's 12-channel output alone is 6 MiB).
  ScratchVector<float> scratch;
  ScratchVector<int32_t> table;
  std::map<std::string, std::pair<std::vector<int64_t>, ScratchVector<float>>> outputs;
  LabelVolume labels;
  int plans_built = 0;
  std::vector<OpTimes> times;  // profiling, one per thread
  MaskScratch masks;           // frustum planning, reused from region to region
  // The F-TSDF's far field of the last run (graph/far_field.h): per value,
  // while it runs, the rows computed (nullptr = the plan's) and the constant
  // rows written.
  FarField far_field;
  std::vector<std::shared_ptr<const RowRanges>> ff_compute;
  std::vector<std::array<std::shared_ptr<const RowRanges>, 3>> ff_fill;
  RowRanges wino_groups;  // run_conv's tile groups (OpScratch::groups), reused layer to layer
  // The chunk of a value streamed through a slab (ValuePlan::in_slab): its
  // planes, and the rows of them that it and its consumers compute and fill.
  ScratchVector<float> slab;
  RowRanges clip_pre, clip_conv, clip_pool, clip_fill;
  // Their far-field runs (phase_ranges' storage), ValuePlan::kept_slot.
  std::array<std::array<std::shared_ptr<RowRanges>, 3>, 2> kept_ranges;
  // The dense outputs of these roles are 0 outside this region (the last
  // frustum run's; empty: not known), so the next frustum run writes only
  // the voxels of either region (`touched`) into them.
  std::vector<uint8_t> outputs_zero_outside;
  std::vector<std::string> outputs_zero_roles;
  std::vector<int32_t> touched;
};

// One layer's profile from its measured wall/CPU time and the threads' part times.
static LayerProfile layer_profile(const CompiledModel& m, Plan& p, int i, const WorkspaceState& ws, int threads,
                                  double wall, double cpu, bool plan_built, bool winograd) {
  const CNode& n = m.values[size_t(i)];
  const ValuePlan& vp = p.values[size_t(i)];
  LayerProfile L;
  L.name = n.name;
  L.op = op_kind_name(n.op);
  if (n.residual >= 0) L.op += "+residual";
  if (n.relu) L.op += "+relu";
  L.cout = n.channels;
  L.cin = n.inputs.empty() ? n.channels : m.values[size_t(n.inputs[0])].channels;
  const RowRanges* computed =
      size_t(i) < ws.ff_compute.size() && ws.ff_compute[size_t(i)] ? ws.ff_compute[size_t(i)].get() : vp.ranges.get();
  L.rows_active = computed ? computed->rows : vp.set->size();
  L.rows_dense = vp.dims.count();
  OpTimes sum;
  for (int t = 0; t < threads; ++t) {
    sum.build += ws.times[size_t(t)].build;
    sum.move += ws.times[size_t(t)].move;
    sum.arith += ws.times[size_t(t)].arith;
  }
  const double parts = sum.build + sum.move + sum.arith;
  const bool conv = n.op == OpKind::conv || n.op == OpKind::deconv;
  if (parts > 0) {
    L.build_s = wall * sum.build / parts;
    L.arith_s = wall * sum.arith / parts;
    L.move_s = std::max(0.0, wall - L.build_s - L.arith_s);
  } else if (conv) {
    L.arith_s = wall;
  } else {
    L.move_s = wall;
  }
  if (plan_built) L.map_build_s = p.map_build_s[size_t(i)];
  L.wall_s = wall;
  L.cpu_s = cpu;
  if (n.op == OpKind::conv || n.op == OpKind::deconv || n.op == OpKind::maxpool) {
    const KernelMap& map = *p.maps[size_t(i)];
    L.kernel_volume = map.volume();
    if (conv) {
      const int64_t macs_per_tap = int64_t(L.cin) * L.cout;
      if (computed != vp.ranges.get()) {  // far field: this run's rows
        std::vector<int32_t> scratch(size_t(map.volume()) * size_t(std::max<int64_t>(1, vp.dims.x)));
        L.flops_executed = 2 * macs_per_tap * computed->present_entries(map, scratch.data());
      } else {
        if (p.present[size_t(i)] < 0) {
          if (vp.ranges) {
            std::vector<int32_t> scratch(size_t(map.volume()) * size_t(std::max<int64_t>(1, vp.dims.x)));
            p.present[size_t(i)] = vp.ranges->present_entries(map, scratch.data());
          } else {
            p.present[size_t(i)] = map.present_entries();
          }
        }
        L.flops_executed = 2 * macs_per_tap * p.present[size_t(i)];
      }
      // Dense equivalent as ssc::model_cost counts it: a conv computes K taps
      // for every output voxel, a deconv scatters every input voxel into K outputs.
      const int64_t dense_rows = n.op == OpKind::conv ? vp.dims.count() : p.values[size_t(n.inputs[0])].dims.count();
      L.flops_dense = 2 * macs_per_tap * map.volume() * dense_rows;
    }
  }
  L.winograd = winograd;
  L.flops_fma = winograd ? L.flops_executed / 27 * 8 : L.flops_executed;
  return L;
}

static std::unique_ptr<Plan> build_plan(const CompiledModel& m, GridDims input, Policy policy,
                                        const LabelVolume* region, bool stream, int threads, MaskScratch& scratch,
                                        PlanTimes* times) {
  Clock::time_point t_start, t_mark;
  if (times) t_start = t_mark = Clock::now();
  // Adds the time since the last mark to `slot` (profiling only).
  auto lap = [&](double& slot) {
    if (!times) return;
    const Clock::time_point t = Clock::now();
    slot += seconds(t_mark, t);
    t_mark = t;
  };
  auto plan = std::make_unique<Plan>();
  plan->model_id = m.id;
  plan->input = input;
  plan->policy = policy;
  plan->stream = stream;
  const std::vector<GridDims> dims = infer_dims(m, input);
  const size_t nv = m.values.size();
  plan->values.resize(nv);
  plan->maps.resize(nv);
  plan->map_build_s.assign(nv, 0.0);
  plan->present.assign(nv, -1);

  // Storage: every value over its whole grid (one full coordinate set per
  // distinct grid, shared so that layers share kernel maps), so every conv
  // between grids runs on the dense kernels (geometry, no tables, no row
  // lookups, bf16 where asked).
  std::vector<std::pair<GridDims, CoordSetPtr>> sets;
  for (size_t i = 0; i < nv; ++i) {
    auto it = std::find_if(sets.begin(), sets.end(), [&](auto& s) { return s.first == dims[i]; });
    if (it == sets.end()) {
      sets.emplace_back(dims[i], CoordSet::full(dims[i]));
      it = sets.end() - 1;
    }
    plan->values[i].set = it->second;
  }
  if (policy == Policy::frustum) {
    // Runs widened to blocks of kFrustumRunBlock voxels along x: 4 computes
    // 2.4% fewer FLOPs than 8 for CGS-SSCNet on the NYU frame and ran the
    // Real-Time models 5-7% faster (2 gave Real-Time slower runs again;
    // docs/performance.md, session 9).
    constexpr int64_t kFrustumRunBlock = 4;
    // Computation: each value only at the voxels it must have for the outputs
    // to be exact on the region (its own mask from required_masks), as runs
    // (RowRanges); a value needed almost everywhere (kFullSetFraction) is
    // computed whole. A computed voxel reads only needed voxels of its inputs
    // (each value's mask contains what its consumers' needed voxels read), so
    // voxels left uncomputed are never read; the outputs are zeroed outside
    // the region. A graph input read only through kernel maps is gathered
    // whole (a copy; its taps are index arithmetic).
    if (!region) throw Error("frustum policy: no evaluated region given");
    plan->region = region->data;
    plan->region_dims = region->dims;
    auto& req = scratch.req;
    required_masks(m, dims, *region, req, scratch.full, kFullSetFraction);
    if (times) lap(times->masks);
    // Each value's runs on its own (independent; the same for any thread count).
#pragma omp parallel for schedule(dynamic) num_threads(threads) if (threads > 1)
    for (int64_t v = 0; v < int64_t(nv); ++v) {
      const size_t i = size_t(v);
      if (scratch.full[i] || (i < size_t(m.num_inputs) && input_read_through_maps_only(m, int(i)))) continue;
      plan->values[i].ranges = RowRanges::from_bits(req[i], kFrustumRunBlock);
    }
  }
  for (size_t i = 0; i < nv; ++i) plan->values[i].dims = dims[i];
  if (times) lap(times->sets);

  // Kernel maps and scratch sizes.
  int max_k = 1;
  for (size_t i = 0; i < nv; ++i) {
    const CNode& n = m.values[i];
    if (n.op != OpKind::conv && n.op != OpKind::deconv && n.op != OpKind::maxpool) continue;
    plan->maps[i] = plan->cache.get(plan->values[size_t(n.inputs[0])].set, plan->values[i].set, n.geom, threads);
    if (times) {
      const double before = times->maps;
      lap(times->maps);
      plan->map_build_s[i] = times->maps - before;  // ~0 for a map another layer built
    }
    max_k = std::max(max_k, n.geom.volume());
    if (n.op != OpKind::maxpool)
      plan->scratch_floats = std::max(plan->scratch_floats,
                                      conv_scratch_floats(m.values[size_t(n.inputs[0])].channels, n.geom.volume(), n.channels));
  }
  plan->scratch_table = map_scratch_entries(max_k);

  // Last use of every value (step = value index; outputs live to the end).
  std::vector<int> last(nv);
  for (size_t i = 0; i < nv; ++i) last[i] = int(i);
  for (size_t i = 0; i < nv; ++i) {
    for (int x : m.values[i].inputs) last[size_t(x)] = std::max(last[size_t(x)], int(i));
    if (m.values[i].residual >= 0) last[size_t(m.values[i].residual)] = std::max(last[size_t(m.values[i].residual)], int(i));
  }
  for (auto& [role, o] : m.outputs) last[size_t(o)] = int(nv);

  // Concat by slices: an input written straight into the concat's rows when it
  // is a node (not a graph input, not a concat), read once by this concat and
  // by no other concat or conv. An input that convs read too keeps rows of its
  // own width and the concat copies it: SSCNet's conv3 layers, which write and
  // read the residual chain the concat takes, ran about a fifth slower on
  // 256-float rows (docs/performance.md, sessions 9 and 10).
  std::vector<int> concat_uses(nv, 0), conv_uses(nv, 0);
  for (size_t i = 0; i < nv; ++i) {
    const CNode& n = m.values[i];
    for (int x : n.inputs) {
      if (n.op == OpKind::concat) ++concat_uses[size_t(x)];
      if (n.op == OpKind::conv || n.op == OpKind::deconv) ++conv_uses[size_t(x)];
    }
    if (n.residual >= 0) ++conv_uses[size_t(n.residual)];
  }
  std::vector<int> concat_of(nv, -1);
  for (size_t i = 0; i < nv; ++i) {
    const CNode& n = m.values[i];
    if (n.op != OpKind::concat) continue;
    for (int x : n.inputs) {
      const CNode& src = m.values[size_t(x)];
      if (src.op != OpKind::input && src.op != OpKind::concat && concat_uses[size_t(x)] == 1 && conv_uses[size_t(x)] == 0)
        concat_of[size_t(x)] = int(i);
    }
  }

  // Values streamed through a slab (RunOptions::stream_slabs). First,
  // pre-activations streamed into their conv:
  // an affine or ReLU of at least kStreamMinBytes that only the next value, a
  // conv, reads, as its input, where that conv is 3x3x3, stride 1, padding = dilation d
  // (same grid), is never stored whole. The conv runs in chunks of K output
  // planes along z (K a multiple of 2d, so that no F(2x2x2, 3x3x3) tile group
  // straddles two chunks); before each, the pre-activation computes the
  // chunk's planes and d more on each side (all that the chunk's taps read)
  // into a slab of K + 2d planes. Each row is computed by the same op from
  // the same inputs as it would be whole, and a conv's rows do not depend on
  // how its calls are cut (conv_kernel.h): the same bits. EdgeNet-D's
  // 240-grid res1.bn1 is 253 MB. Not when the conv's residual is the
  // pre-activation's input (y = x + conv(bn(x))): the conv may write its
  // output over it (overwrites_residual below) while later chunks still read it.
  if (stream) {
    // Planes per chunk for a conv of dilation d whose streamed value (grid g,
    // `channels`) is worth it: a multiple of 2d, and at least two chunks; 0 if not.
    auto chunk_planes = [](GridDims g, int channels, int d) {
      const int step = 2 * d, K = (kStreamChunkPlanes + step - 1) / step * step;
      const bool worth = g.count() * channels * int64_t(sizeof(float)) >= kStreamMinBytes && g.z >= 2 * K;
      return worth ? K : 0;
    };
    std::vector<int> uses(nv, 0);
    for (size_t i = 0; i < nv; ++i) {
      for (int x : m.values[i].inputs) ++uses[size_t(x)];
      if (m.values[i].residual >= 0) ++uses[size_t(m.values[i].residual)];
    }
    for (size_t c = 0; c < nv; ++c) {
      const CNode& n = m.values[c];
      if (n.op != OpKind::conv || n.inputs.size() != 1) continue;
      const size_t a = size_t(n.inputs[0]);
      const CNode& an = m.values[a];
      const MapGeometry& g = n.geom;
      if ((an.op != OpKind::affine && an.op != OpKind::relu) || a + 1 != c || uses[a] != 1 || last[a] != int(c) ||
          concat_of[a] >= 0 || n.residual == an.inputs[0] || g.kernel != 3 || g.stride != 1 || g.transposed ||
          g.padding != g.dilation || !(dims[a] == dims[c]))
        continue;
      const int K = chunk_planes(dims[a], an.channels, g.dilation);
      if (!K) continue;
      const int64_t plane = int64_t(dims[a].x) * dims[a].y;
      plan->values[a].in_slab = true;
      plan->values[c].stream_from = int(a);
      plan->values[c].chunk_planes = K;
      plan->slab_floats = std::max(plan->slab_floats, (K + 2 * int64_t(g.dilation)) * plane * an.channels);
      last[size_t(an.inputs[0])] = std::max(last[size_t(an.inputs[0])], int(c));  // the chunks read it there
    }
    // A residual block pooled as it is computed: a 2x2x2 max pool, stride 2,
    // that alone reads the value before it, a conv as above (3x3x3, stride
    // 1, padding = dilation, at least kStreamMinBytes) whose residual is a
    // 1x1 conv of the same grid that this conv alone reads. Neither conv is
    // stored whole: in chunks of K planes (a multiple of 2d, even) the 1x1
    // conv writes its rows into the slab, the conv writes its output over
    // them (as overwrites_residual below: a row's residual is read just
    // before that row is stored) and the pool takes the chunk's K/2 planes.
    // A pool's output plane reads only its two input planes, and the convs
    // read their inputs, stored whole, not the slab: the same bits. SSCNet's
    // 120-grid stage: conv1_1 (63 MB), reduction2_1 and conv2_1 (127 MB each)
    // were alive together; now conv1_1, conv2_1 and the slab.
    for (size_t pv = 1; pv < nv; ++pv) {
      const CNode& pn = m.values[pv];
      const size_t cv = pv - 1;
      const CNode& cn = m.values[cv];
      const MapGeometry& g = cn.geom;
      if (pn.op != OpKind::maxpool || pn.geom.kernel != 2 || pn.geom.stride != 2 || pn.geom.padding != 0 ||
          pn.geom.transposed || size_t(pn.inputs[0]) != cv || cn.op != OpKind::conv || cn.inputs.size() != 1 ||
          cn.residual < 0 || g.kernel != 3 || g.stride != 1 || g.transposed || g.padding != g.dilation)
        continue;
      const size_t rv = size_t(cn.residual);
      const CNode& rn = m.values[rv];
      if (rn.op != OpKind::conv || rn.inputs.size() != 1 || rn.residual >= 0 || rn.geom.kernel != 1 ||
          rn.geom.stride != 1 || rn.geom.transposed)
        continue;
      const size_t xv = size_t(rn.inputs[0]), cin = size_t(cn.inputs[0]);
      bool clear = true;  // no other streamed value waits between them (one slab, one kept slot each)
      for (size_t k = rv; k <= pv; ++k) clear = clear && !plan->values[k].in_slab && plan->values[k].stream_from < 0;
      const int K = chunk_planes(dims[cv], cn.channels, g.dilation);
      if (!K || !clear || uses[cv] != 1 || uses[rv] != 1 || last[cv] != int(pv) || last[rv] != int(cv) ||
          concat_of[cv] >= 0 || concat_of[rv] >= 0 || !(dims[rv] == dims[cv]) || !(dims[xv] == dims[cv]) ||
          dims[cv].z % 2)
        continue;
      const int64_t plane = int64_t(dims[cv].x) * dims[cv].y;
      plan->values[rv].in_slab = plan->values[cv].in_slab = true;
      plan->values[rv].kept_slot = 0;
      plan->values[cv].kept_slot = 1;
      plan->values[pv].chain_conv = int(cv);
      plan->values[pv].chunk_planes = K;
      plan->slab_floats = std::max(plan->slab_floats, K * plane * cn.channels);
      last[xv] = std::max(last[xv], int(pv));  // both convs' inputs are read by the pool's chunks
      last[cin] = std::max(last[cin], int(pv));
    }
  }

  // A conv whose residual it reads last writes its output over the residual's
  // rows (same grid, channels and row stride): every kernel reads a row's
  // residual right before it stores that row (conv_kernel.h), and no other
  // row reads it. SSCNet's conv2_2 over reduction2_1: 133 MB at the 120 grid.
  auto overwrites_residual = [&](size_t i) {
    const CNode& n = m.values[i];
    if (n.op != OpKind::conv || n.residual < 0 || concat_of[i] >= 0) return false;
    const size_t r = size_t(n.residual);
    const CNode& rn = m.values[r];
    return last[r] == int(i) && rn.op != OpKind::input && rn.op != OpKind::concat && concat_of[r] < 0 &&
           rn.channels == n.channels && dims[r] == dims[i] && plan->values[r].buffer >= 0 &&
           plan->values[r].stride == n.channels && !plan->values[r].in_concat;
  };
  for (size_t i = 0; i < nv; ++i) {
    ValuePlan& vp = plan->values[i];
    const CNode& n = m.values[i];
    if (concat_of[i] >= 0) continue;  // placed with its concat
    if (vp.in_slab) {                 // lives in the slab
      vp.stride = n.channels;
      continue;
    }
    if (overwrites_residual(i)) {
      const ValuePlan& rp = plan->values[size_t(n.residual)];
      vp.buffer = rp.buffer;
      vp.stride = rp.stride;
      Buffer& rb = plan->buffers[size_t(rp.buffer)];
      rb.last = std::max(rb.last, last[i]);
      continue;
    }
    Buffer b;
    vp.stride = n.channels;
    b.floats = vp.set->size() * vp.stride;
    b.first = int(i);
    b.last = last[i];
    vp.buffer = int(plan->buffers.size());
    if (n.op == OpKind::concat) {
      int64_t col = 0;
      for (int x : n.inputs) {
        if (concat_of[size_t(x)] == int(i)) {
          ValuePlan& sp = plan->values[size_t(x)];
          sp.buffer = vp.buffer;
          sp.col = col;
          sp.stride = n.channels;
          sp.in_concat = true;
          b.first = std::min(b.first, x);
          b.last = std::max(b.last, last[size_t(x)]);
        }
        col += m.values[size_t(x)].channels;
      }
    }
    plan->buffers.push_back(b);
  }
  // Greedy first-fit by size, largest first, over lifetimes.
  std::vector<int> order(plan->buffers.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = int(i);
  std::stable_sort(order.begin(), order.end(),
                   [&](int a, int b) { return plan->buffers[size_t(a)].floats > plan->buffers[size_t(b)].floats; });
  std::vector<int> placed;
  for (int bi : order) {
    Buffer& b = plan->buffers[size_t(bi)];
    std::vector<std::pair<int64_t, int64_t>> busy;
    for (int pi : placed) {
      const Buffer& o = plan->buffers[size_t(pi)];
      if (o.first <= b.last && b.first <= o.last) busy.emplace_back(o.offset, o.offset + align_up(o.floats));
    }
    std::sort(busy.begin(), busy.end());
    int64_t off = 0;
    for (auto& [s, e] : busy) {
      if (off + align_up(b.floats) <= s) break;
      off = std::max(off, e);
    }
    b.offset = off;
    plan->arena_floats = std::max(plan->arena_floats, off + align_up(b.floats));
    placed.push_back(bi);
  }
  if (times) {
    lap(times->arena);
    times->total = seconds(t_start, Clock::now());
  }
  return plan;
}

static bool plan_matches(const Plan& p, const CompiledModel& m, GridDims input, Policy policy, const LabelVolume* region,
                         bool stream) {
  if (p.model_id != m.id || !(p.input == input) || p.policy != policy || p.stream != stream) return false;
  if (policy == Policy::frustum) return region && region->dims == p.region_dims && region->data == p.region;
  return true;
}

static void write_labels(const CompiledModel& m, WorkspaceState& ws, const std::vector<int>& ranks,
                         const LabelVolume* region, int threads) {
  const auto& fine = ws.outputs.at("fine");
  RefineInput in;
  in.fine = fine.second.data();
  in.classes = int(fine.first[0]);
  if (in.classes < 1 || in.classes > 255)
    throw Error("labels: the 'fine' output has " + std::to_string(in.classes) + " channels; labels need 1 to 255 classes");
  const GridDims g{int(fine.first[3]), int(fine.first[2]), int(fine.first[1])};
  in.n = g.count();
  for (int r : ranks) in.add_rank(r, ws.outputs.at("rank" + std::to_string(r)).second.data());
  in.taxonomy = m.info.taxonomy ? &*m.info.taxonomy : nullptr;
  in.region = region ? region->data.data() : nullptr;
  if (ws.labels.dims != g) ws.labels = LabelVolume(g, 0);
  uint8_t* out = ws.labels.data.data();
  const int64_t chunk = 4096;
  const int64_t chunks = (in.n + chunk - 1) / chunk;
#pragma omp parallel for schedule(static) num_threads(threads) if (threads > 1)
  for (int64_t ci = 0; ci < chunks; ++ci) refine_labels(in, ci * chunk, std::min(in.n, (ci + 1) * chunk), out);
}

void execute(const CompiledModel& m, std::span<const float> input, const std::vector<int64_t>& shape_in,
             WorkspaceState& ws, const RunOptions& opt) {
  // Shape: [C, z, y, x], [1, C, z, y, x] or [z, y, x] (C = 1).
  const int channels = m.values[0].channels;
  if (m.num_inputs != 1) throw Error("model: graphs with several inputs are not supported by run()");
  std::vector<int64_t> shape = shape_in;
  if (shape.size() == 5) {
    if (shape[0] != 1) throw Error("input: batch size must be 1, got " + std::to_string(shape[0]));
    shape.erase(shape.begin());
  }
  if (shape.size() == 3) shape.insert(shape.begin(), 1);
  auto shape_text = [&] {
    std::string s;
    for (size_t i = 0; i < shape_in.size(); ++i) s += (i ? "x" : "") + std::to_string(shape_in[i]);
    return s;
  };
  if (shape.size() != 4) throw Error("input: expected a [C, z, y, x] volume, got shape " + shape_text());
  if (shape[0] != channels)
    throw Error("input: the model takes " + std::to_string(channels) + " channel(s), the input has " + std::to_string(shape[0]));
  for (int i = 1; i < 4; ++i)
    if (shape[size_t(i)] <= 0 || shape[size_t(i)] > 4096) throw Error("input: absurd grid in shape " + shape_text());
  const GridDims grid{int(shape[3]), int(shape[2]), int(shape[1])};
  if (m.info.input_grid.count() > 0 && !(grid == m.info.input_grid))
    throw Error("input: the model expects a " + dims_text(m.info.input_grid) +
                " (x,y,z) grid, got shape " + shape_text());
  if (int64_t(input.size()) != grid.count() * channels)
    throw Error("input: shape " + shape_text() + " needs " + std::to_string(grid.count() * channels) +
                " values, the buffer has " + std::to_string(input.size()));
  for (float v : input)
    if (!std::isfinite(v)) throw Error("input: contains NaN or infinity");

  std::vector<int> ranks;
  if (opt.labels) {
    if (!m.outputs.count("fine")) throw Error("model: no 'fine' output to label");
    if (opt.ranks) {
      ranks = *opt.ranks;
    } else {
      for (int r = 1; r <= 3; ++r)
        if (m.rank_value[size_t(r)] >= 0) ranks.push_back(r);
    }
    std::sort(ranks.begin(), ranks.end());
    for (size_t i = 0; i < ranks.size(); ++i) {
      const int r = ranks[i];
      if (r < 1 || r > 3 || m.rank_value[size_t(r)] < 0)
        throw Error("ranks: the model predicts no rank " + std::to_string(r));
      if (i && ranks[i - 1] == r) throw Error("ranks: rank " + std::to_string(r) + " is listed twice");
    }
    if (!ranks.empty() && !m.info.taxonomy) throw Error("ranks: the model carries no taxonomy, so coarse ranks cannot refine");
  }
  if (opt.policy == Policy::frustum && !opt.region) throw Error("frustum policy: no evaluated region given");
  if (opt.precision == Precision::bf16 && !bf16_supported())
    throw Error(std::string("precision bf16: needs AVX-512 with AVX512_BF16 (") +
                (cpu_features().avx512_bf16 ? "disabled by SSC_ISA=" + std::string(isa_name(selected_isa()))
                                            : std::string("this CPU lacks it")) + "); use fp32");

  const int threads = opt.threads > 0 ? opt.threads : omp_get_max_threads();
  RunProfile* prof = opt.profile;
  Clock::time_point t_run;
  if (prof) {
    t_run = Clock::now();
    *prof = RunProfile{};
  }
  bool built = false;
  PlanTimes pt;
  if (!ws.plan || !plan_matches(*ws.plan, m, grid, opt.policy, opt.region, opt.stream_slabs)) {
    ws.plan.reset();  // the old plan's maps and sets go before the new ones are built
    ws.plan = build_plan(m, grid, opt.policy, opt.region, opt.stream_slabs, threads, ws.masks,
                         prof ? &pt : nullptr);
    ++ws.plans_built;
    built = true;
  }
  Plan& p = *ws.plan;
  if (prof) {
    prof->plan_built = built;
    prof->plan_s = pt.total;
    prof->plan_masks_s = pt.masks;
    prof->plan_sets_s = pt.sets;
    prof->plan_maps_s = pt.maps;
    prof->plan_arena_s = pt.arena;
    if (ws.times.size() < size_t(threads)) ws.times.resize(size_t(threads));
    prof->layers.reserve(m.values.size());
  }
  if (ws.arena_floats < p.arena_floats) {
    ws.arena = alloc_arena(size_t(p.arena_floats));
    ws.arena_floats = p.arena_floats;
  }
  if (ws.scratch.size() < p.scratch_floats * size_t(threads)) ws.scratch.resize(p.scratch_floats * size_t(threads));
  if (ws.table.size() < p.scratch_table * size_t(threads)) ws.table.resize(p.scratch_table * size_t(threads));
  if (ws.slab.size() < size_t(p.slab_floats)) ws.slab.resize(size_t(p.slab_floats));
  OpScratch sc{threads, ws.scratch.data(), p.scratch_floats, ws.table.data(), p.scratch_table,
               prof ? ws.times.data() : nullptr, nullptr, &ws.wino_groups};

  auto view = [&](int v) {
    const ValuePlan& vp = p.values[size_t(v)];
    const Buffer& b = p.buffers[size_t(vp.buffer)];
    return FeatureView{ws.arena.get() + b.offset + vp.col, vp.set->size(), m.values[size_t(v)].channels, vp.stride};
  };

  // The F-TSDF's far field (graph/far_field.h): the phases of this input
  // here; each value's rows to compute and to write as constants just before
  // it runs, valid until the next value's (every value's runs at once would
  // outweigh the phases' bits).
  const size_t nv = m.values.size();
  const bool far = opt.skip_far_field && m.num_inputs == 1 && m.values[0].channels == 1 &&
                   grid.count() >= kFarFieldMinVoxels;
  ws.ff_compute.assign(far ? nv : 0, nullptr);
  ws.ff_fill.assign(far ? nv : 0, {});
  if (far) {
    Clock::time_point t_ff;
    if (prof) t_ff = Clock::now();
    FarFieldCalls calls;
    calls.dims.resize(nv);
    calls.in_stride.assign(nv, 0);
    calls.identity.assign(nv, 0);
    calls.bf16 = opt.precision == Precision::bf16;
    calls.winograd = opt.winograd;
    for (size_t i = 0; i < nv; ++i) {
      calls.dims[i] = p.values[i].dims;
      const CNode& n = m.values[i];
      if (n.op == OpKind::conv) {
        calls.in_stride[i] = p.values[size_t(n.inputs[0])].stride;
        calls.identity[i] = p.maps[i]->identity();
      }
    }
    analyse_far_field(m, calls, input.data(), ws.far_field, threads);
    if (prof) prof->far_field_s = seconds(t_ff, Clock::now());
  }

  for (size_t i = 0; i < m.values.size(); ++i) {
    const CNode& n = m.values[i];
    if (far && ws.far_field.active[i] && n.op != OpKind::input) {
      Clock::time_point t_ff;
      if (prof) t_ff = Clock::now();
      // Frustum: only where the value is needed at all.
      const LineBits* needed = p.values[i].ranges ? &ws.masks.req[i] : nullptr;
      // A value streamed through the slab (in_slab) is computed by a later
      // value, after other values' calls: its runs get storage of their own.
      phase_ranges(ws.far_field, i, needed, 8, ws.ff_compute[i], ws.ff_fill[i],
                   p.values[i].in_slab ? &ws.kept_ranges[size_t(p.values[i].kept_slot)] : nullptr);
      if (prof) prof->far_field_s += seconds(t_ff, Clock::now());
    }
    if (p.values[i].in_slab) continue;  // computed in chunks by a later value (build_plan: streamed values)
    const FeatureView out = view(int(i));
    Clock::time_point t_layer;
    double c_layer = 0;
    if (prof) {
      for (int t = 0; t < threads; ++t) ws.times[size_t(t)] = OpTimes{};
      c_layer = cpu_seconds();
      t_layer = Clock::now();
    }
    auto in = [&](size_t k) { return ConstFeatureView(view(n.inputs[k])); };
    const RowRanges* rr = p.values[i].ranges.get();
    if (far && ws.ff_compute[i]) rr = ws.ff_compute[i].get();
    sc.ranges = rr;
    const bool bf16 = opt.precision == Precision::bf16;
    bool winograd = false;  // the conv ran as Winograd F(2x2x2, 3x3x3) (profile: its FMA count)
    // The streamed values this one computes chunk by chunk (in_slab), each
    // with its own part of the time for its profile row.
    struct Part {
      int value = -1;
      bool winograd = false;
      double wall = 0, cpu = 0;
      std::vector<OpTimes> times;
    };
    std::array<Part, 2> parts;
    auto timed = [&](Part& part, auto&& fn) {
      if (!prof) return fn();
      const std::vector<OpTimes> mine(ws.times.begin(), ws.times.begin() + threads);
      std::fill(ws.times.begin(), ws.times.begin() + threads, OpTimes{});
      const double c0 = cpu_seconds();
      const Clock::time_point t0 = Clock::now();
      fn();
      part.wall += seconds(t0, Clock::now());
      part.cpu += cpu_seconds() - c0;
      part.times.resize(size_t(threads));
      for (int t = 0; t < threads; ++t) {
        part.times[size_t(t)].build += ws.times[size_t(t)].build;
        part.times[size_t(t)].move += ws.times[size_t(t)].move;
        part.times[size_t(t)].arith += ws.times[size_t(t)].arith;
      }
      std::copy(mine.begin(), mine.end(), ws.times.begin());
    };
    // A streamed value's rows to compute, and its constant rows in [r0, r1) into `dst`.
    auto rows_of = [&](int v) {
      return far && ws.ff_compute[size_t(v)] ? ws.ff_compute[size_t(v)].get() : p.values[size_t(v)].ranges.get();
    };
    auto fill_window = [&](int v, FeatureView dst, GridDims g, int64_t r0, int64_t r1) {
      if (!far || !ws.ff_compute[size_t(v)]) return;
      for (int q = 1; q <= 2; ++q)
        if (ws.ff_fill[size_t(v)][size_t(q)]) {
          clip_rows(ws.ff_fill[size_t(v)][size_t(q)].get(), g, r0, r1, ws.clip_fill);
          run_fill(ws.far_field.constant[size_t(v)][size_t(q)].data(), dst, ws.clip_fill, threads);
        }
    };
    auto conv_call = [&](const CNode& c, const KernelMap& map, ConstFeatureView src, const ConstFeatureView* res,
                         FeatureView dst) {
      const float* wino = call_weights_wino(c, bf16, opt.winograd);
      run_conv(map, src, c.weights.data(), c.bias.empty() ? nullptr : c.bias.data(), res, dst, c.relu, sc,
               call_weights_bf16(c, bf16), wino);
      return wino != nullptr;
    };
    switch (n.op) {
      case OpKind::input: gather_dense(input.data(), n.channels, *p.values[i].set, out, threads); break;
      case OpKind::conv:
      case OpKind::deconv: {
        ConstFeatureView res;
        if (n.residual >= 0) res = view(n.residual);
        const int pre = p.values[i].stream_from;
        if (pre < 0) {
          winograd = conv_call(n, *p.maps[i], in(0), n.residual >= 0 ? &res : nullptr, out);
          break;
        }
        // Chunks of K output planes, each after its pre-activation's planes
        // and d more on each side, into the slab (build_plan).
        const CNode& an = m.values[size_t(pre)];
        const GridDims g = p.values[i].dims;
        const int64_t P = int64_t(g.x) * g.y, K = p.values[i].chunk_planes, d = n.geom.dilation;
        const int ca = an.channels;
        const ConstFeatureView src = view(an.inputs[0]);
        parts[0].value = pre;
        for (int64_t z0 = 0; z0 < g.z; z0 += K) {
          const int64_t z1 = std::min<int64_t>(g.z, z0 + K), s0 = std::max<int64_t>(0, z0 - d),
                        s1 = std::min<int64_t>(g.z, z1 + d);
          const FeatureView slab{ws.slab.data() - s0 * P * ca, out.rows, ca, ca};  // planes [s0, s1)
          timed(parts[0], [&] {
            clip_rows(rows_of(pre), g, s0 * P, s1 * P, ws.clip_pre);
            if (an.op == OpKind::affine)
              run_affine(src, an.scale.data(), an.shift.data(), an.relu, slab, threads, &ws.clip_pre);
            else
              run_relu(src, slab, threads, &ws.clip_pre);
            fill_window(pre, slab, g, s0 * P, s1 * P);
          });
          clip_rows(rr, g, z0 * P, z1 * P, ws.clip_conv);
          sc.ranges = &ws.clip_conv;
          winograd = conv_call(n, *p.maps[i], ConstFeatureView(slab), n.residual >= 0 ? &res : nullptr, out);
        }
        sc.ranges = rr;
        break;
      }
      case OpKind::maxpool: {
        const int cv = p.values[i].chain_conv;
        if (cv < 0) {
          run_maxpool(*p.maps[i], in(0), out, sc);
          break;
        }
        // Chunks of K planes of the conv's grid: its residual (a 1x1 conv) into
        // the slab, the conv over it in place, then this pool's K/2 planes (build_plan).
        const int rv = m.values[size_t(cv)].residual;
        const CNode& cn = m.values[size_t(cv)];
        const CNode& rn = m.values[size_t(rv)];
        const GridDims g = p.values[size_t(cv)].dims, go = p.values[i].dims;
        const int64_t P = int64_t(g.x) * g.y, Po = int64_t(go.x) * go.y, K = p.values[i].chunk_planes;
        const int ch = cn.channels;
        const ConstFeatureView conv_in = view(cn.inputs[0]), res_in = view(rn.inputs[0]);
        parts[0].value = rv;
        parts[1].value = cv;
        for (int64_t z0 = 0; z0 < g.z; z0 += K) {
          const int64_t z1 = std::min<int64_t>(g.z, z0 + K);
          const FeatureView slab{ws.slab.data() - z0 * P * ch, p.values[size_t(cv)].set->size(), ch, ch};
          timed(parts[0], [&] {
            clip_rows(rows_of(rv), g, z0 * P, z1 * P, ws.clip_pre);
            sc.ranges = &ws.clip_pre;
            parts[0].winograd = conv_call(rn, *p.maps[size_t(rv)], res_in, nullptr, slab);
            fill_window(rv, slab, g, z0 * P, z1 * P);
          });
          timed(parts[1], [&] {
            clip_rows(rows_of(cv), g, z0 * P, z1 * P, ws.clip_conv);
            sc.ranges = &ws.clip_conv;
            const ConstFeatureView res(slab);
            parts[1].winograd = conv_call(cn, *p.maps[size_t(cv)], conv_in, &res, slab);
            fill_window(cv, slab, g, z0 * P, z1 * P);
          });
          clip_rows(rr, go, z0 / 2 * Po, (z1 + 1) / 2 * Po, ws.clip_pool);
          sc.ranges = &ws.clip_pool;
          run_maxpool(*p.maps[i], ConstFeatureView(slab), out, sc);
        }
        sc.ranges = rr;
        break;
      }
      case OpKind::affine: run_affine(in(0), n.scale.data(), n.shift.data(), n.relu, out, threads, rr); break;
      case OpKind::relu: run_relu(in(0), out, threads, rr); break;
      case OpKind::add: run_add(in(0), in(1), n.relu, out, threads, rr); break;
      case OpKind::softmax: run_softmax(in(0), out, threads, rr); break;
      case OpKind::concat: {
        int64_t col = 0;
        for (size_t k = 0; k < n.inputs.size(); ++k) {
          const ConstFeatureView src = in(k);
          if (!p.values[size_t(n.inputs[k])].in_concat) {
            FeatureView dst{out.data + col, out.rows, src.channels, out.stride};
            run_copy(src, dst, threads, rr);
          }
          col += src.channels;
        }
        break;
      }
    }
    if (far && ws.ff_compute[i]) {  // the far field's constant rows
      bool noop = n.op == OpKind::concat;  // a concat whose inputs wrote their slices (their constants too)
      for (int x : n.inputs) noop = noop && p.values[size_t(x)].in_concat;
      for (int q = 1; q <= 2 && !noop; ++q)
        if (ws.ff_fill[i][size_t(q)]) run_fill(ws.far_field.constant[i][size_t(q)].data(), out, *ws.ff_fill[i][size_t(q)], threads);
    }
    if (prof) {
      double wall = seconds(t_layer, Clock::now()), cpu = cpu_seconds() - c_layer;
      const std::vector<OpTimes> mine(ws.times.begin(), ws.times.begin() + threads);
      for (Part& part : parts) {  // the streamed values' rows first, in the order they ran
        if (part.value < 0) continue;
        wall -= part.wall;
        cpu -= part.cpu;
        part.times.resize(size_t(threads));
        std::copy(part.times.begin(), part.times.end(), ws.times.begin());
        prof->layers.push_back(layer_profile(m, p, part.value, ws, threads, part.wall, part.cpu, built, part.winograd));
      }
      std::copy(mine.begin(), mine.end(), ws.times.begin());
      prof->layers.push_back(layer_profile(m, p, int(i), ws, threads, wall, cpu, built, winograd));
    }
    if (far) {
      ws.ff_compute[i].reset();
      ws.ff_fill[i] = {};
      for (const Part& part : parts)
        if (part.value >= 0) {
          ws.ff_compute[size_t(part.value)].reset();
          ws.ff_fill[size_t(part.value)] = {};
        }
    }
  }
  Clock::time_point t_out;
  if (prof) t_out = Clock::now();

  // Dense outputs, 0 outside the region with the frustum policy. After a
  // frustum run they are 0 outside its region already: then only the voxels
  // of the old or the new region are written (a few percent of the volume).
  const uint8_t* keep = opt.policy == Policy::frustum ? opt.region->data.data() : nullptr;
  const bool incremental = keep && ws.outputs_zero_outside.size() == opt.region->data.size();
  if (incremental) {
    const uint8_t* old = ws.outputs_zero_outside.data();
    ws.touched.clear();
    for (size_t e = 0; e < opt.region->data.size(); ++e)
      if (keep[e] | old[e]) ws.touched.push_back(int32_t(e));
  }
  const std::vector<std::string> zero_roles = std::move(ws.outputs_zero_roles);
  ws.outputs_zero_outside.clear();  // not known while they are written
  ws.outputs_zero_roles.clear();
  for (const auto& [role, o] : m.outputs) {
    const ValuePlan& vp = p.values[size_t(o)];
    auto& slot = ws.outputs[role];
    const int c = m.values[size_t(o)].channels;
    const std::vector<int64_t> out_shape{c, vp.dims.z, vp.dims.y, vp.dims.x};
    const bool same_slot = slot.first == out_shape && slot.second.size() == size_t(vp.dims.count() * c) &&
                           std::find(zero_roles.begin(), zero_roles.end(), role) != zero_roles.end();
    slot.first = out_shape;
    slot.second.resize(size_t(vp.dims.count() * c));
    if (incremental && same_slot && (vp.set->is_full() || vp.set->dense_lookup()))
      scatter_dense_at(view(o), *vp.set, keep, ws.touched, slot.second.data(), threads);
    else
      scatter_dense_kept(view(o), *vp.set, keep, slot.second.data(), threads);
  }
  if (keep) {
    ws.outputs_zero_outside = opt.region->data;
    for (const auto& [role, o] : m.outputs) ws.outputs_zero_roles.push_back(role);
  }
  if (opt.labels) write_labels(m, ws, ranks, opt.policy == Policy::frustum ? opt.region : nullptr, threads);
  if (prof) {
    const Clock::time_point t_end = Clock::now();
    prof->outputs_s = seconds(t_out, t_end);
    prof->total_s = seconds(t_run, t_end);
  }
}

}  // namespace ssc::engine

namespace ssc {

Policy parse_policy(const std::string& name) {
  if (name == "dense") return Policy::dense;
  if (name == "frustum") return Policy::frustum;
  throw Error("policy: unknown policy '" + name + "' (dense or frustum)");
}
const char* policy_name(Policy p) { return p == Policy::dense ? "dense" : "frustum"; }

Precision parse_precision(const std::string& name) {
  if (name == "fp32") return Precision::fp32;
  if (name == "bf16") return Precision::bf16;
  throw Error("precision: unknown precision '" + name + "' (fp32 or bf16)");
}
const char* precision_name(Precision p) { return p == Precision::fp32 ? "fp32" : "bf16"; }
bool bf16_supported() {
  return engine::selected_isa() == engine::Isa::avx512 && engine::cpu_features().avx512_bf16;
}

Model Model::compile(const GraphDef& graph, const WeightMap& weights, ModelInfo info) {
  Model m;
  m.impl_ = engine::compile_graph(graph, weights, std::move(info));
  return m;
}

static const engine::CompiledModel& checked(const std::shared_ptr<const engine::CompiledModel>& p) {
  if (!p) throw Error("model: not loaded");
  return *p;
}

const ModelInfo& Model::info() const { return checked(impl_).info; }
int Model::input_channels() const { return checked(impl_).values[0].channels; }
std::vector<std::string> Model::output_roles() const {
  std::vector<std::string> r;
  for (auto& [role, v] : checked(impl_).outputs) r.push_back(role);
  return r;
}
std::vector<int> Model::ranks() const {
  std::vector<int> r;
  for (int k = 1; k <= 3; ++k)
    if (checked(impl_).rank_value[size_t(k)] >= 0) r.push_back(k);
  return r;
}
GridDims Model::output_grid(GridDims input_grid) const {
  const auto& m = checked(impl_);
  const auto dims = engine::infer_dims(m, input_grid);
  auto it = m.outputs.find("fine");
  return dims[size_t(it != m.outputs.end() ? it->second : m.outputs.begin()->second)];
}
void Model::run(std::span<const float> input, const std::vector<int64_t>& shape, Workspace& ws,
                const RunOptions& options) const {
  engine::execute(checked(impl_), input, shape, *ws.state_, options);
}

Workspace::Workspace() : state_(std::make_unique<engine::WorkspaceState>()) {}
Workspace::~Workspace() = default;
Workspace::Workspace(Workspace&&) noexcept = default;
Workspace& Workspace::operator=(Workspace&&) noexcept = default;

OutputView Workspace::output(const std::string& role) const {
  auto it = state_->outputs.find(role);
  if (it == state_->outputs.end()) throw Error("workspace: no output '" + role + "' (run the model first)");
  return OutputView{it->second.first, std::span<const float>(it->second.second)};
}
const LabelVolume& Workspace::labels() const { return state_->labels; }
size_t Workspace::bytes() const {
  size_t b = size_t(state_->arena_floats) * sizeof(float) + state_->scratch.size() * sizeof(float) +
             state_->slab.size() * sizeof(float) +
             state_->table.size() * sizeof(int32_t) + state_->labels.data.size();
  for (auto& [r, o] : state_->outputs) b += o.second.size() * sizeof(float);
  for (auto& mask : state_->masks.req) b += mask.bits.capacity() * sizeof(uint64_t);
  return b;
}
int Workspace::plans_built() const { return state_->plans_built; }

int64_t RunProfile::flops_executed() const {
  int64_t f = 0;
  for (const auto& l : layers) f += l.flops_executed;
  return f;
}
int64_t RunProfile::flops_dense() const {
  int64_t f = 0;
  for (const auto& l : layers) f += l.flops_dense;
  return f;
}

}  // namespace ssc
