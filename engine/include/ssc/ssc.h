/* ssc C API: load a frozen model (.sscm), run it on F-TSDF volumes, read the
 * logits and refined labels. Opaque handles, status codes, and a per-thread
 * last-error message; no C++ exception ever crosses this boundary.
 *
 *   ssc_model* m; ssc_workspace* ws;
 *   if (ssc_model_load("m.sscm", &m) != SSC_OK) puts(ssc_last_error());
 *   ssc_workspace_create(&ws);
 *   int64_t shape[4] = {1, 240, 144, 240};            // [C, z, y, x]
 *   ssc_run(m, ws, tsdf, shape, 4, NULL);
 *   const float* fine; int64_t s[4]; ssc_output(ws, "fine", &fine, s);
 *   const uint8_t* labels; ssc_labels(ws, &labels, s);   // s = {z, y, x}
 *
 * A model may be shared by any number of threads; a workspace belongs to one
 * thread at a time. Pointers returned by ssc_output/ssc_labels stay valid until
 * the next ssc_run on that workspace or its destruction. */
#ifndef SSC_SSC_H
#define SSC_SSC_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef enum ssc_status {
  SSC_OK = 0,
  SSC_ERROR_INVALID_ARGUMENT = 1, /* null pointer, unknown role, bad option */
  SSC_ERROR_BAD_INPUT = 2,        /* a file or input volume that is wrong (message says what) */
  SSC_ERROR_OUT_OF_MEMORY = 3,
  SSC_ERROR_INTERNAL = 4
} ssc_status;

typedef struct ssc_model ssc_model;
typedef struct ssc_workspace ssc_workspace;

typedef struct ssc_run_options {
  int policy;            /* 0 = dense, 1 = frustum */
  const uint8_t* region; /* frustum: evaluated-region mask at the output grid (z, y, x), non-zero = evaluated */
  int64_t region_dims[3];/* its (z, y, x) */
  const int* ranks;      /* refinement ranks; used when ranks_set != 0 */
  int num_ranks;
  int ranks_set;         /* 0 = every rank the model predicts */
  int threads;           /* 0 = OpenMP default */
} ssc_run_options;

/* "0.1.0" */
const char* ssc_version(void);
/* The message of this thread's last failed call ("" if none). */
const char* ssc_last_error(void);
const char* ssc_status_name(ssc_status s);

ssc_status ssc_model_load(const char* path, ssc_model** out);
void ssc_model_free(ssc_model* model);
/* Input grid from the model's metadata, as (x, y, z); channels of the input. */
ssc_status ssc_model_input(const ssc_model* model, int64_t grid_xyz[3], int* channels);

ssc_status ssc_workspace_create(ssc_workspace** out);
void ssc_workspace_free(ssc_workspace* ws);

void ssc_run_options_init(ssc_run_options* options);
/* input: float32 C-order of the given shape ([C,z,y,x], [1,C,z,y,x] or [z,y,x]); options may be NULL. */
ssc_status ssc_run(const ssc_model* model, ssc_workspace* ws, const float* input, const int64_t* shape, int rank,
                   const ssc_run_options* options);
/* Output of a role ("fine", "rank1", ...): shape [C, z, y, x]. */
ssc_status ssc_output(const ssc_workspace* ws, const char* role, const float** data, int64_t shape[4]);
/* Refined labels, shape [z, y, x]. */
ssc_status ssc_labels(const ssc_workspace* ws, const uint8_t** data, int64_t shape[3]);

#ifdef __cplusplus
}
#endif
#endif /* SSC_SSC_H */
