// The OpenImageIO plugin: image textures through a TextureSystem with a bounded cache. Built as a
// module and loaded with dlopen by image_sampler.cpp, so only processes that need it pay for it.
#include <OpenImageIO/texture.h>

#include <cmath>
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "image_sampler.h"

namespace {

using namespace OIIO;
using shiftstack::render::ImageSampler;

float srgb_to_linear(float v) {
  return v <= 0.04045f ? v / 12.92f : std::pow((v + 0.055f) / 1.055f, 2.4f);
}

class OiioSampler final : public ImageSampler {
 public:
  struct Image {
    TextureSystem::TextureHandle* handle = nullptr;
    int channels = 3;
    bool srgb = false;
  };
  explicit OiioSampler(TextureSystem* ts) : ts_(ts) {}
  // The process-wide TextureSystem is never destroyed: OpenImageIO 2.4's TextureSystem::destroy
  // deletes through the wrong type (AddressSanitizer: new-delete-type-mismatch), and the shared
  // instance keeps its cache for the next Renderer of the process.
  ~OiioSampler() override = default;
  std::vector<Image> images;

  void sample(int i, float s, float t, float* rgb) const override {
    const Image& im = images[size_t(i)];
    TextureOpt opt;
    opt.swrap = opt.twrap = TextureOpt::WrapPeriodic;
    opt.interpmode = TextureOpt::InterpBilinear;
    opt.mipmode = TextureOpt::MipModeNoMIP;
    float v[3] = {0, 0, 0};
    const int n = im.channels >= 3 ? 3 : 1;
    if (!ts_->texture(im.handle, ts_->get_perthread_info(), opt, s, t, 0, 0, 0, 0, n, v)) {
      (void)ts_->geterror();
      v[0] = v[1] = v[2] = 0.0f;
    }
    if (n == 1) v[1] = v[2] = v[0];
    for (int c = 0; c < 3; ++c) rgb[c] = im.srgb ? srgb_to_linear(v[c]) : v[c];
  }

  TextureSystem* ts_;
};

}  // namespace

extern "C" ImageSampler* shiftstack_create_image_sampler(const char* const* paths, int n,
                                                         float cache_mb, char* err, int err_len) {
  auto fail = [&](const std::string& why) -> ImageSampler* {
    std::snprintf(err, size_t(err_len), "%s", why.c_str());
    return nullptr;
  };
  TextureSystem* ts = TextureSystem::create(true);
  if (!ts) return fail("cannot create an OpenImageIO TextureSystem");
  ts->attribute("max_memory_MB", cache_mb);
  ts->attribute("autotile", 64);
  auto sampler = std::make_unique<OiioSampler>(ts);
  for (int i = 0; i < n; ++i) {
    const ustring name(paths[i]);
    OiioSampler::Image im;
    im.handle = ts->get_texture_handle(name);
    int channels = 0;
    if (!im.handle || !ts->get_texture_info(name, 0, ustring("channels"), TypeInt, &channels)) {
      std::string why = ts->geterror();
      return fail(std::string(paths[i]) + ": cannot read the texture" +
                  (why.empty() ? std::string() : ": " + why));
    }
    im.channels = channels;
    ImageSpec spec;
    if (ts->get_imagespec(name, 0, spec)) {
      const std::string cs = spec.get_string_attribute("oiio:ColorSpace");
      im.srgb = cs == "sRGB" ||
                (cs.empty() && (spec.format == TypeDesc::UINT8 || spec.format == TypeDesc::UINT16));
    }
    sampler->images.push_back(im);
  }
  return sampler.release();
}
