# ssc::formats knows bytes on disk: SSCNet .bin/.png, .npy, the F-TSDF, the
# class taxonomy, the frozen-weights format (.sscm) and checkpoint readers.
ssc_add_library(formats PUBLIC_DEPS OpenMP::OpenMP_CXX PRIVATE_DEPS PNG::PNG ZLIB::ZLIB cereal::cereal)
# Bit-exact SSCNet arithmetic (F-TSDF, downsampling) must not change with -march:
# forbid the compiler from fusing a*b+c into FMA. -fno-math-errno: sqrt and the
# like set no errno (nothing here reads it), so they vectorise; values unchanged.
target_compile_options(ssc_formats PRIVATE -ffp-contract=off -fno-math-errno)
