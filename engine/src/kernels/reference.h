// Reference kernels: the test oracle for every op. Plain loops straight from
// the definitions, working from voxel coordinates (CoordSet::find), never
// through kernel maps, packed weights or tiling, and accumulating in double.
// Weights are in PyTorch layouts. Inactive input voxels count as zeros
// (outside the grid = zero padding); max pooling takes the max over the
// active voxels of the window (0 if none).
#pragma once
#include <cstdint>
#include <vector>

#include "ssc/formats/taxonomy.h"
#include "tensor/features.h"

namespace ssc::engine::reference {

// weight [cout, cin, k, k, k]
SparseTensor conv3d(const SparseTensor& in, const CoordSetPtr& out_set, const float* weight, const float* bias,
                    int cout, int kernel, int stride, int dilation, int padding, bool relu);
// weight [cin, cout, k, k, k]; the scatter form of the definition:
// out[i*stride - padding + k*dilation] += in[i] * w[:, :, k].
SparseTensor deconv3d(const SparseTensor& in, const CoordSetPtr& out_set, const float* weight, const float* bias,
                      int cout, int kernel, int stride, int dilation, int padding, bool relu);
SparseTensor maxpool3d(const SparseTensor& in, const CoordSetPtr& out_set, int kernel, int stride);
SparseTensor affine(const SparseTensor& in, const float* scale, const float* shift, bool relu);
SparseTensor relu(const SparseTensor& in);
SparseTensor add(const SparseTensor& a, const SparseTensor& b, bool relu);
SparseTensor concat(const std::vector<const SparseTensor*>& parts);
SparseTensor softmax(const SparseTensor& in);
// First maximum wins.
std::vector<int32_t> argmax(const SparseTensor& in);

// Paper eqs. 5-7 for one voxel: fine logits (num_classes[4]) and, per chosen
// rank r, that rank's raw logits. B = 1 for every class equal to the maximum.
int refine_voxel(const float* fine, int fine_classes, const std::vector<std::pair<int, const float*>>& ranks,
                 const Taxonomy& taxonomy);

}  // namespace ssc::engine::reference
