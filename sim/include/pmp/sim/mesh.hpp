// Meshes for the task suite, loaded with assimp (OBJ, STL, PLY, glTF, ... whatever assimp
// reads) and handed to MuJoCo as inline <mesh vertex= face=> assets.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace pmp::sim {

/// A triangle mesh: vertices [V,3] (m, the file's frame) and faces [F,3] (vertex indices).
struct TriangleMesh {
  std::vector<float> vertices;
  std::vector<int> faces;
  size_t vertex_count() const { return vertices.size() / 3; }
  size_t face_count() const { return faces.size() / 3; }
};

/// Loads every mesh of a file through assimp (triangulated, identical vertices joined, scenes'
/// node transforms applied) into one TriangleMesh. Throws std::runtime_error naming the file
/// and assimp's message if it does not load or holds no triangles.
TriangleMesh load_mesh_file(const std::filesystem::path& file);
/// The same from bytes in memory; `hint` is the format's file extension ("obj", "ply", "stl").
TriangleMesh load_mesh_memory(const std::string& bytes, const std::string& hint);

/// The suite's meshes, generated as files in common formats (then read back with assimp):
/// a hexagonal prism (OBJ text; circumradius `radius`, height 2 `half_height`, a vertex on +x)
/// and a triangular prism (ASCII PLY; same parameters).
std::string hex_prism_obj(double radius, double half_height);
std::string triangular_prism_ply(double radius, double half_height);

/// MJCF `vertex="..." face="..."` attributes of a mesh.
std::string mjcf_mesh_attributes(const TriangleMesh& mesh);

}  // namespace pmp::sim
