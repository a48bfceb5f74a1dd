#include "image_sampler.h"

#include <dlfcn.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>

#include "core/error.h"

namespace shiftstack::render {

namespace {

// Where the plugin may be: $SHIFTSTACK_PLUGIN_DIR, beside the executable, one folder up (tests
// live in build/tests/), and the build folder it was made in.
std::vector<std::filesystem::path> plugin_candidates() {
  std::vector<std::filesystem::path> v;
  if (const char* d = std::getenv("SHIFTSTACK_PLUGIN_DIR")) v.emplace_back(d);
  std::error_code ec;
  const auto exe = std::filesystem::read_symlink("/proc/self/exe", ec);
  if (!ec) {
    v.push_back(exe.parent_path());
    v.push_back(exe.parent_path().parent_path());
  }
#ifdef SHIFTSTACK_PLUGIN_BUILD_DIR
  v.emplace_back(SHIFTSTACK_PLUGIN_BUILD_DIR);
#endif
  return v;
}

CreateImageSamplerFn load_plugin() {
  static CreateImageSamplerFn fn = []() -> CreateImageSamplerFn {
    std::string tried;
    for (const auto& dir : plugin_candidates()) {
      const auto path = dir / kImagePluginName;
      std::error_code ec;
      if (!std::filesystem::exists(path, ec)) {
        tried += (tried.empty() ? "" : ", ") + dir.string();
        continue;
      }
      void* h = dlopen(path.c_str(), RTLD_NOW | RTLD_LOCAL);
      if (!h) throw Error(path.string(), std::string("cannot load the plugin: ") + dlerror());
      auto* f = reinterpret_cast<CreateImageSamplerFn>(dlsym(h, kCreateImageSamplerSymbol));
      if (!f) throw Error(path.string(), "not a shiftstack image plugin");
      return f;  // never unloaded: OpenImageIO keeps threads and caches until exit
    }
    throw Error(kImagePluginName, "not found (image textures need it; looked in " + tried +
                                      "; set SHIFTSTACK_PLUGIN_DIR)");
  }();
  return fn;
}

}  // namespace

std::unique_ptr<ImageSampler> open_image_sampler(const std::vector<std::string>& paths,
                                                 float cache_mb) {
  const CreateImageSamplerFn create = load_plugin();
  std::vector<const char*> p;
  for (auto& s : paths) p.push_back(s.c_str());
  char err[1024] = {};
  ImageSampler* s = create(p.data(), int(p.size()), cache_mb, err, int(sizeof err));
  if (!s) {
    const std::string e = err;
    const size_t colon = e.find(": ");
    if (colon != std::string::npos) throw Error(e.substr(0, colon), e.substr(colon + 2));
    throw Error("texture", e);
  }
  return std::unique_ptr<ImageSampler>(s);
}

}  // namespace shiftstack::render
