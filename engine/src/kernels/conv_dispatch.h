// ISA-specific implementations of the conv_kernel contract (conv_kernel.h) and
// the run-time choice between them. Each fast kernel lives in its own file
// compiled with a function-level target (conv_avx512.cpp, conv_avx2.cpp), so
// the binary still runs on CPUs without those instructions; they are only
// called when cpu_features() says the CPU has them.
//
// Both fast kernels use only the scratch-free, allocation-free path described
// in conv_avx512.cpp (a small stack panel); they ignore ConvKernelArgs::scratch.
#pragma once
#include "kernels/conv_kernel.h"
#include "kernels/cpu_features.h"

namespace ssc::engine {

using ConvKernelFn = void (*)(const ConvKernelArgs&);

void conv_kernel_avx512(const ConvKernelArgs& a);  // requires isa_supported(Isa::avx512)
void conv_kernel_avx2(const ConvKernelArgs& a);    // requires isa_supported(Isa::avx2)
// Whether conv_kernel_avx512 runs this call through its staged dense path
// (geometry, 16/32/64 input channels, stride 1 or 2, scratch given): the path
// that also has the bf16 variant.
bool conv_avx512_has_dense_path(const ConvKernelArgs& a);
// Whether conv_kernel_avx512's staged dense path sums this call's rows with
// the kx taps of a line inside the channel loop (16 or fewer output channels,
// stride 1, 3-wide kernel, float32; conv_avx512.cpp): bits that differ from
// the table path's within float rounding.
bool conv_avx512_shares_kx_taps(const ConvKernelArgs& a);
// Whether conv_kernel_avx512 runs a float32 call through the x-vectorised
// dense path for few output channels (conv_avx512_xvec.cpp: geometry,
// conv_xvec_serves, scratch given; bf16 calls keep their path), and that path
// itself.
bool conv_avx512_has_xvec_path(const ConvKernelArgs& a);
void conv_avx512_xvec(const ConvKernelArgs& a);  // requires conv_avx512_has_xvec_path(a)

// Whether conv_kernel_avx512 runs a float32 call through the Winograd F(2x2x2, 3x3x3)
// path (conv_avx512_wino.cpp: geometry, weights_wino, conv_wino_serves,
// scratch given; bf16 calls keep their path), and that path itself.
bool conv_avx512_has_wino_path(const ConvKernelArgs& a);
void conv_avx512_wino(const ConvKernelArgs& a);  // requires conv_avx512_has_wino_path(a)

// The kernel for one ISA: conv_kernel_avx512, conv_kernel_avx2, or
// conv_kernel for Isa::portable. Throws ssc::Error when the CPU lacks that ISA.
// Note: conv_kernel() itself dispatches to conv_kernel_fast(), so it is the
// Eigen path only in a process started with SSC_ISA=portable (the tests and
// bench_conv re-run themselves that way).
ConvKernelFn conv_kernel_for(Isa isa);

// The fast kernel for selected_isa() (hardware capped by SSC_ISA), or nullptr
// when that is the portable path. conv_kernel() wires it in with
//   if (const ConvKernelFn f = conv_kernel_fast()) return f(a);
ConvKernelFn conv_kernel_fast();

// Runs a call with a.dense set through `fn` on its implied table, built for
// chunks of rows in a stack buffer (no allocation): how the kernels without a
// direct dense path serve such calls.
void conv_dense_via_table(const ConvKernelArgs& a, ConvKernelFn fn);

// Runs a call with a.wino_grouped set through `fn` as one call per member of
// its tile group inside the grid, without it: its rows, then the other
// members' (how every kernel and path other than F(2x2x2, 3x3x3) serves
// tile groups).
void conv_ungroup(const ConvKernelArgs& a, ConvKernelFn fn);

}  // namespace ssc::engine
