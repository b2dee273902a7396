// ssc export: a label volume as a coloured voxel mesh (PLY) for MeshLab, Blender, Open3D.
#include <cstdio>
#include <memory>

#include "command.h"
#include "ssc/formats/error.h"
#include "ssc/render.h"

namespace {

struct Options {
  std::string labels, bin, out;
  bool ascii = false, hide_ceiling = false;
};

void run(const Options& o) {
  const ssc::PictureLabels v = ssc::load_picture_labels(o.labels, o.bin);
  std::vector<bool> hidden(256, false);
  if (o.hide_ceiling) hidden[1] = true;
  const ssc::VoxelMesh mesh = ssc::voxel_faces(v.labels, v.origin, v.voxel_size, hidden);
  ssc::write_file_atomic(o.out, ssc::voxel_ply(mesh, ssc::sscnet_palette(), !o.ascii));
  std::printf("%s: %zu faces (%zu triangles), %zu vertices\n", o.out.c_str(), mesh.triangles.size() / 6,
              mesh.triangles.size() / 3, mesh.vertices.size() / 3);
}

ssc::tools::Command reg("export", "Write a label volume as a coloured voxel mesh (PLY)", [](CLI::App& app) {
  auto o = std::make_shared<Options>();
  app.add_option("--labels", o->labels, "Label volume .npy (uint8, 12-class ids) or ground truth .bin")->required();
  app.add_option("--bin", o->bin, "Ground truth .bin: places the volume in metres and hides voxels outside the room");
  app.add_option("--out", o->out, "Output .ply")->required();
  app.add_flag("--ascii", o->ascii, "ASCII PLY (default: binary little-endian)");
  app.add_flag("--hide-ceiling", o->hide_ceiling, "Leave the ceiling out");
  return [o] { run(*o); };
});

}  // namespace
