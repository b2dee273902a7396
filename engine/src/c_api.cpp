// The C API (ssc/ssc.h) over ssc::Model and ssc::Workspace. Every entry point
// catches everything: ssc::Error -> SSC_ERROR_BAD_INPUT, bad_alloc ->
// SSC_ERROR_OUT_OF_MEMORY, anything else -> SSC_ERROR_INTERNAL; the message
// goes to a thread-local last-error string.
#include "ssc/ssc.h"

#include <new>
#include <string>

#include "ssc/engine.h"
#include "ssc/formats/error.h"

struct ssc_model {
  ssc::Model model;
};
struct ssc_workspace {
  ssc::Workspace ws;
};

namespace {

thread_local std::string g_last_error;

ssc_status set_error(ssc_status s, const std::string& msg) {
  g_last_error = msg;
  return s;
}

template <class F>
ssc_status guarded(F&& f) {
  try {
    g_last_error.clear();
    return f();
  } catch (const ssc::Error& e) {
    return set_error(SSC_ERROR_BAD_INPUT, e.what());
  } catch (const std::bad_alloc&) {
    return set_error(SSC_ERROR_OUT_OF_MEMORY, "out of memory");
  } catch (const std::exception& e) {
    return set_error(SSC_ERROR_INTERNAL, std::string("internal error: ") + e.what());
  } catch (...) {
    return set_error(SSC_ERROR_INTERNAL, "internal error");
  }
}

ssc_status null_arg(const char* what) { return set_error(SSC_ERROR_INVALID_ARGUMENT, std::string(what) + " is NULL"); }

}  // namespace

extern "C" {

const char* ssc_version(void) { return "0.1.0"; }
const char* ssc_last_error(void) { return g_last_error.c_str(); }

const char* ssc_status_name(ssc_status s) {
  switch (s) {
    case SSC_OK: return "ok";
    case SSC_ERROR_INVALID_ARGUMENT: return "invalid argument";
    case SSC_ERROR_BAD_INPUT: return "bad input";
    case SSC_ERROR_OUT_OF_MEMORY: return "out of memory";
    case SSC_ERROR_INTERNAL: return "internal error";
  }
  return "unknown status";
}

ssc_status ssc_model_load(const char* path, ssc_model** out) {
  if (!out) return null_arg("out");
  *out = nullptr;
  if (!path) return null_arg("path");
  return guarded([&] {
    *out = new ssc_model{ssc::Model::load(path)};
    return SSC_OK;
  });
}

void ssc_model_free(ssc_model* model) { delete model; }

ssc_status ssc_model_input(const ssc_model* model, int64_t grid_xyz[3], int* channels) {
  if (!model) return null_arg("model");
  return guarded([&] {
    const ssc::GridDims g = model->model.info().input_grid;
    if (grid_xyz) {
      grid_xyz[0] = g.x;
      grid_xyz[1] = g.y;
      grid_xyz[2] = g.z;
    }
    if (channels) *channels = model->model.input_channels();
    return SSC_OK;
  });
}

ssc_status ssc_workspace_create(ssc_workspace** out) {
  if (!out) return null_arg("out");
  return guarded([&] {
    *out = new ssc_workspace{};
    return SSC_OK;
  });
}

void ssc_workspace_free(ssc_workspace* ws) { delete ws; }

void ssc_run_options_init(ssc_run_options* o) {
  if (!o) return;
  *o = ssc_run_options{};
}

ssc_status ssc_run(const ssc_model* model, ssc_workspace* ws, const float* input, const int64_t* shape, int rank,
                   const ssc_run_options* options) {
  if (!model) return null_arg("model");
  if (!ws) return null_arg("workspace");
  if (!input) return null_arg("input");
  if (!shape) return null_arg("shape");
  if (rank < 1 || rank > 5) return set_error(SSC_ERROR_INVALID_ARGUMENT, "rank must be 3, 4 or 5");
  return guarded([&] {
    std::vector<int64_t> dims(shape, shape + rank);
    int64_t count = 1;
    for (int64_t d : dims) {
      if (d <= 0 || d > (int64_t(1) << 31)) throw ssc::Error("input: shape has a non-positive or absurd dimension");
      count *= d;
      if (count > (int64_t(1) << 34)) throw ssc::Error("input: shape is absurdly large");
    }
    ssc::RunOptions ro;
    ssc::LabelVolume region;
    if (options) {
      if (options->policy != 0 && options->policy != 1)
        throw ssc::Error("options: policy must be 0 (dense) or 1 (frustum)");
      ro.policy = options->policy == 1 ? ssc::Policy::frustum : ssc::Policy::dense;
      ro.threads = options->threads;
      if (options->ranks_set) {
        if (options->num_ranks < 0 || options->num_ranks > 3 || (options->num_ranks > 0 && !options->ranks))
          throw ssc::Error("options: ranks must be 0 to 3 values");
        ro.ranks = std::vector<int>(options->ranks, options->ranks + options->num_ranks);
      }
      if (ro.policy == ssc::Policy::frustum) {
        if (!options->region) throw ssc::Error("options: frustum policy needs a region");
        const int64_t z = options->region_dims[0], y = options->region_dims[1], x = options->region_dims[2];
        if (x <= 0 || y <= 0 || z <= 0 || x > 4096 || y > 4096 || z > 4096)
          throw ssc::Error("options: region dims are not positive or absurd");
        region = ssc::LabelVolume(ssc::GridDims{int(x), int(y), int(z)}, 0);
        std::copy(options->region, options->region + region.data.size(), region.data.begin());
        ro.region = &region;
      }
    }
    model->model.run(std::span<const float>(input, size_t(count)), dims, ws->ws, ro);
    return SSC_OK;
  });
}

ssc_status ssc_output(const ssc_workspace* ws, const char* role, const float** data, int64_t shape[4]) {
  if (!ws) return null_arg("workspace");
  if (!role) return null_arg("role");
  if (!data) return null_arg("data");
  return guarded([&] {
    const ssc::OutputView v = ws->ws.output(role);
    *data = v.values.data();
    if (shape)
      for (int i = 0; i < 4; ++i) shape[i] = v.shape[size_t(i)];
    return SSC_OK;
  });
}

ssc_status ssc_labels(const ssc_workspace* ws, const uint8_t** data, int64_t shape[3]) {
  if (!ws) return null_arg("workspace");
  if (!data) return null_arg("data");
  return guarded([&] {
    const ssc::LabelVolume& l = ws->ws.labels();
    if (l.data.empty()) throw ssc::Error("workspace: no labels (run the model first, with labels on)");
    *data = l.data.data();
    if (shape) {
      shape[0] = l.dims.z;
      shape[1] = l.dims.y;
      shape[2] = l.dims.x;
    }
    return SSC_OK;
  });
}

}  // extern "C"
