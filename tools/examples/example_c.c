/* The same through the C API. */
#include <stdio.h>
#include <stdlib.h>

#include "ssc/ssc.h"

int main(int argc, char** argv) {
  if (argc != 2) {
    fprintf(stderr, "usage: %s MODEL.sscm\n", argv[0]);
    return 2;
  }
  ssc_model* model = NULL;
  if (ssc_model_load(argv[1], &model) != SSC_OK) {
    fprintf(stderr, "error: %s\n", ssc_last_error());
    return 1;
  }
  int64_t grid[3];
  int channels = 0;
  ssc_model_input(model, grid, &channels);
  const int64_t n = grid[0] * grid[1] * grid[2] * channels;
  float* tsdf = malloc(sizeof(float) * (size_t)n);
  for (int64_t i = 0; i < n; ++i) tsdf[i] = 0.001f;
  ssc_workspace* ws = NULL;
  ssc_workspace_create(&ws);
  const int64_t shape[4] = {channels, grid[2], grid[1], grid[0]};
  int rc = 0;
  if (ssc_run(model, ws, tsdf, shape, 4, NULL) != SSC_OK) {
    fprintf(stderr, "error: %s\n", ssc_last_error());
    rc = 1;
  } else {
    const float* fine;
    int64_t s[4];
    ssc_output(ws, "fine", &fine, s);
    printf("fine logits [%lld, %lld, %lld, %lld], first %g\n", (long long)s[0], (long long)s[1], (long long)s[2],
           (long long)s[3], (double)fine[0]);
  }
  /* A wrong shape is a status, not a crash. */
  const int64_t bad[3] = {1, 2, 3};
  if (ssc_run(model, ws, tsdf, bad, 3, NULL) == SSC_OK) rc = 1;
  else printf("wrong shape refused: %s\n", ssc_last_error());
  ssc_workspace_free(ws);
  ssc_model_free(model);
  free(tsdf);
  return rc;
}
