// Pictures of voxel volumes and depth frames: Embree ray-traced coloured cubes
// (exposed faces only, Lambert + ambient shading, dark voxel edges), depth
// colour maps, captions in a small embedded bitmap font, and PLY export.
//
//   ssc::VoxelView view = ssc::camera_view(bin.pose, bin.origin, voxel_size, 640, 480);
//   ssc::RgbImage img = ssc::render_voxels(labels60, palette, view);
//   ssc::write_png_rgb("scene.png", img);
#pragma once
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "ssc/formats/image.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/volume.h"

namespace ssc {

using Palette = std::vector<std::array<uint8_t, 3>>;
// SSCNet's 12-class palette (protocol section 5).
const Palette& sscnet_palette();

// The exposed faces of the voxels with 0 < label < 255 (and label not hidden),
// as a triangle mesh in world metres (SSCNet axes: world X = grid z, Y = grid x,
// Z = grid y; the min corner of voxel (0,0,0) at `origin`). Two triangles per
// face; face_label[t] is the voxel's label for triangle t, face_axis[t] the
// face normal axis in world (0 = X, 1 = Y, 2 = Z).
struct VoxelMesh {
  std::vector<float> vertices;
  std::vector<uint32_t> triangles;
  std::vector<uint8_t> face_label, face_axis;
  std::array<float, 3> lo{}, hi{};  // bounds of the mesh (world); lo > hi when empty
  std::array<float, 3> origin{};
  float voxel_size = 1.0f;
};
VoxelMesh voxel_faces(const LabelVolume& labels, const std::array<float, 3>& origin, float voxel_size,
                      const std::vector<bool>& hidden = {});

// A pinhole camera in world coordinates.
struct VoxelView {
  int width = 640, height = 480;
  std::array<float, 3> eye{};
  std::array<float, 9> rotation{};  // camera-to-world, row-major; camera x right, y down, z forward
  float fx = 518.8579f, fy = 518.8579f, cx = 320.0f, cy = 240.0f;
};
// The depth camera itself (NYU intrinsics scaled to width x height).
VoxelView camera_view(const Pose& pose, int width, int height);
// An oblique view from above and behind the depth camera (or from the grid's
// -Y side when `pose` is null), framing the mesh bounds.
VoxelView overview_view(const VoxelMesh& mesh, const Pose* pose, int width, int height);

// Ray-traced picture (2x2 supersampled), white background. Labels without a
// palette entry are an ssc::Error.
RgbImage render_voxels(const VoxelMesh& mesh, const Palette& palette, const VoxelView& view);

// Depth colour map (turbo, near = blue, far = red) over [lo, hi] metres (hi <= lo:
// 0 .. the frame's maximum); missing depth is black.
RgbImage render_depth(const DepthImage& depth, float lo = 0.0f, float hi = 0.0f);

// Captions: text in the embedded 5x7 font (ASCII; lower case drawn as upper
// case), `scale` pixels per font pixel.
void draw_text(RgbImage& img, int x, int y, const std::string& text, int scale, std::array<uint8_t, 3> colour);
int text_width(const std::string& text, int scale);
// Panels side by side with a caption strip above each (captions may be empty).
RgbImage compose_panels(const std::vector<RgbImage>& panels, const std::vector<std::string>& captions);

// A label volume ready for pictures: 12-class ids, placed in the world.
struct PictureLabels {
  LabelVolume labels;
  std::array<float, 3> origin{};
  float voxel_size = 1.0f;  // metres with a .bin, else grid units
};
// `path`: a .npy label volume (uint8) or a ground-truth .bin (36 -> 12 and
// downsampled to 60x36x60 as evaluation does). `bin` (may be empty; a .bin
// `path` is its own): its origin places the volume and its room hides the
// voxels outside it; the grid must then be 240x144x240 divided by 1, 2, 4 or 8.
PictureLabels load_picture_labels(const std::string& path, const std::string& bin);

// A coloured voxel mesh (exposed faces as quads with per-face colours) as PLY:
// binary little-endian or ASCII; vertices in world metres.
std::string voxel_ply(const VoxelMesh& mesh, const Palette& palette, bool binary);

}  // namespace ssc
