// Public interface of the render library: a Scene plus settings in, strips of pass pixels out.
// Pure compute: no file I/O, no knowledge of the filter, the stream or the EXR format.
#pragma once

#include <cstdint>
#include <memory>
#include <string>

#include "core/image.h"
#include "core/pass_meta.h"
#include "render/scene.h"

namespace shiftstack::render {

struct RenderSettings {
  int width = 320;
  int height = 240;
  int spp = 8;        // samples per pixel in each pass
  int max_depth = 8;  // path vertices after the camera
  uint64_t seed = 0;
  float texture_cache_mb = 256.0f;  // image texture cache (OpenImageIO), not in the pixels' hash
};

// What a scene uses, so the renderer can skip what it lacks and say so.
struct SceneFeatures {
  int area_light_triangles = 0;
  bool environment = false;
  bool textures = false;
  bool dielectrics = false;
  bool conductors = false;
};

// What the renderer does not do for a scene because the scene gives it nothing to do, e.g.
// "light sampling (no area lights); environment lookups (no environment)"; empty if nothing.
std::string left_out_summary(const SceneFeatures& f);

class Renderer {
 public:
  Renderer(std::shared_ptr<const Scene> scene, const RenderSettings& settings);
  ~Renderer();
  Renderer(const Renderer&) = delete;
  Renderer& operator=(const Renderer&) = delete;

  // Renders rows out.region() (full width expected, any rows) of pass `pass` with camera shift
  // `shift` (per pass, or per pixel for Sobol) into `out` (all channels present in out.channels()).
  // Each value is the mean over the pass's samples. Deterministic: depends only on scene, settings,
  // pass, shift and pixel, never on threads or on which rows are rendered together. Parallel over
  // pixels (TBB).
  void render_rows(int pass, const PassShift& shift, PlanarImage& out) const;

  const RenderSettings& settings() const { return settings_; }
  const Scene& scene() const { return *scene_; }
  SceneFeatures features() const;
  // The power of two (its exponent) the depth AOV is best read in: the unit the scene is traced
  // in (nearest its extent, Scene::unit_exponent; PassMeta::depth_unit).
  int depth_unit() const;
  // Hash of the scene description and every setting that changes the pixels (not the pass index).
  std::string settings_hash(ShiftScheme scheme, int passes) const;

  struct Impl;

 private:
  std::shared_ptr<const Scene> scene_;
  RenderSettings settings_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace shiftstack::render
