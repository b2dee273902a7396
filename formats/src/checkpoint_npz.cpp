// NumPy .npz: a zip of .npy members (np.savez / np.savez_compressed), one per tensor,
// named "<tensor name>.npy".
#include "checkpoint_common.h"
#include "checkpoint_zip.h"
#include "ssc/formats/checkpoint.h"
#include "ssc/formats/error.h"
#include "ssc/formats/npy.h"

namespace ssc {

WeightMap read_npz_weights(const std::string& path) {
  const std::string bytes = read_file(path);
  if (!detail::looks_like_zip(bytes)) fail(path, "is not an .npz file (not a zip archive)");
  detail::ZipArchive zip(path, bytes);
  WeightMap out;
  for (const auto& e : zip.entries()) {
    if (e.name.size() < 5 || e.name.compare(e.name.size() - 4, 4, ".npy") != 0)
      fail(path, "member '" + e.name + "' is not an .npy array");
    const std::string name = e.name.substr(0, e.name.size() - 4);
    const std::string npy = zip.read(e);
    const NpyArray a = parse_npy(path + ":" + e.name, reinterpret_cast<const uint8_t*>(npy.data()), npy.size());
    detail::add_weight(out, path, name, a.dtype, a.shape, a.bytes.data(), 0, detail::contiguous_strides(a.shape));
  }
  if (out.empty()) fail(path, "holds no floating-point tensors");
  return out;
}

}  // namespace ssc
