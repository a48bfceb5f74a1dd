// Image textures for the renderer, sampled through OpenImageIO's TextureSystem. OpenImageIO lives
// in a plugin (libshiftstack_oiio.so) that is loaded only when a scene has image textures: linking
// it into every process cost 120 MB of RSS at start-up (docs/ARCHITECTURE.md, Memory).
#pragma once

#include <memory>
#include <string>
#include <vector>

namespace shiftstack::render {

class ImageSampler {
 public:
  virtual ~ImageSampler() = default;
  // Bilinear, wrapping lookup of texture i at (s, t) (s right, t down, [0,1) per period); linear
  // RGB out (8- and 16-bit integer images are taken as sRGB-encoded and decoded).
  virtual void sample(int i, float s, float t, float* rgb) const = 0;
};

// Opens every file (Error(path, reason) if one cannot be read), with a texture cache of at most
// cache_mb megabytes.
std::unique_ptr<ImageSampler> open_image_sampler(const std::vector<std::string>& paths,
                                                 float cache_mb);

// What the plugin exports: returns null and a reason in err on failure.
using CreateImageSamplerFn = ImageSampler* (*)(const char* const* paths, int n, float cache_mb,
                                               char* err, int err_len);
inline constexpr const char* kCreateImageSamplerSymbol = "shiftstack_create_image_sampler";
inline constexpr const char* kImagePluginName = "libshiftstack_oiio.so";

}  // namespace shiftstack::render
