// Small EXR inputs written by the tests: an RGB file of one plane, and the passes.json that lists
// such files (shifts in x only); a pass read whole.
#pragma once

#include <ImfChannelList.h>
#include <ImfDeepFrameBuffer.h>
#include <ImfDeepScanLineOutputPart.h>
#include <ImfFrameBuffer.h>
#include <ImfHeader.h>
#include <ImfMultiPartOutputFile.h>
#include <ImfOutputPart.h>
#include <ImfPartType.h>
#include <ImfTiledOutputPart.h>
#include <half.h>

#include <fstream>
#include <string>
#include <vector>

#include "stream/pass_io.h"

namespace testutil {

// `path`: a ZIP EXR with channels R, G and B, each `plane` (W x H, row-major), and `attrs`.
inline void write_grey_exr(const std::string& path, int W, int H, const std::vector<float>& plane,
                           const shiftstack::stream::ExrAttributes& attrs = {}) {
  const float* planes[3] = {plane.data(), plane.data(), plane.data()};
  shiftstack::stream::ExrWriter w(path, W, H, {"R", "G", "B"}, shiftstack::stream::Compression::Zip,
                                  attrs);
  w.write_rows(0, H, planes, size_t(W));
  w.commit();
}

// Pass `h` read whole: the channels of `want` (constant ones filled with their value).
inline shiftstack::PlanarImage read_pass(const shiftstack::stream::PassHeader& h,
                                         shiftstack::ChannelSet want) {
  shiftstack::PlanarImage img(h.data_window, want);
  float* dst[shiftstack::kNumChannels] = {};
  for (int c = 0; c < shiftstack::kNumChannels; ++c)
    if (want.has(shiftstack::channel_at(c))) dst[c] = img.plane(shiftstack::channel_at(c));
  shiftstack::stream::PassReader(h).read_rows(h.data_window.y0, h.data_window.y1, want, dst,
                                              size_t(h.data_window.width()));
  return img;
}

// One part of a multi-part file for write_multipart_exr: its name, channels (planes W x H,
// row-major) and layout (HALF channels from `half_from` on; tiles of tile_w x tile_h where tile_w
// > 0, else scanlines).
struct ExrPart {
  ExrPart() = default;
  ExrPart(std::string n, std::vector<std::string> ch, std::vector<const float*> pl,
          Imf::Compression comp = Imf::ZIP_COMPRESSION)
      : name(std::move(n)), channels(std::move(ch)), planes(std::move(pl)), compression(comp) {}
  std::string name;
  std::vector<std::string> channels;
  std::vector<const float*> planes;
  Imf::Compression compression = Imf::ZIP_COMPRESSION;
  size_t half_from = SIZE_MAX;
  int tile_w = 0, tile_h = 0;
  Imath::Box2i data_window;  // empty: 0,0 .. W-1,H-1
  bool deep = false;         // deep scanlines (FLOAT, one sample a pixel: the planes' values)
};

// `path`: a multi-part EXR (OpenEXR 2.0) of `parts`, written part after part.
inline void write_multipart_exr(const std::string& path, int W, int H,
                                const std::vector<ExrPart>& parts) {
  std::vector<Imf::Header> headers;
  for (const ExrPart& p : parts) {
    Imf::Header h(W, H);
    if (!p.data_window.isEmpty()) h.dataWindow() = p.data_window;
    h.setName(p.name);
    h.compression() = p.compression;
    for (size_t c = 0; c < p.channels.size(); ++c)
      h.channels().insert(p.channels[c], Imf::Channel(c >= p.half_from ? Imf::HALF : Imf::FLOAT));
    if (p.deep) {
      h.setType(Imf::DEEPSCANLINE);
      h.setVersion(1);
    } else if (p.tile_w > 0) {
      h.setType(Imf::TILEDIMAGE);
      h.setTileDescription(Imf::TileDescription(p.tile_w, p.tile_h, Imf::ONE_LEVEL));
    } else {
      h.setType(Imf::SCANLINEIMAGE);
    }
    headers.push_back(h);
  }
  Imf::MultiPartOutputFile out(path.c_str(), headers.data(), int(headers.size()));
  for (size_t k = 0; k < parts.size(); ++k) {
    const ExrPart& p = parts[k];
    const Imath::Box2i dw = headers[k].dataWindow();
    const int pw = dw.max.x - dw.min.x + 1, ph = dw.max.y - dw.min.y + 1;
    // the part's pixels: the planes' values from (dw.min) on, HALF ones rounded
    std::vector<std::vector<float>> f(p.channels.size());
    std::vector<std::vector<half>> h(p.channels.size());
    Imf::FrameBuffer fb;
    for (size_t c = 0; c < p.channels.size(); ++c) {
      f[c].resize(size_t(pw) * ph);
      for (int y = 0; y < ph; ++y)
        for (int x = 0; x < pw; ++x)
          f[c][size_t(y) * pw + x] = p.planes[c][size_t(y + dw.min.y) * W + x + dw.min.x];
      char* base;
      size_t sz;
      if (c >= p.half_from) {
        h[c].assign(f[c].begin(), f[c].end());
        base = (char*)h[c].data();
        sz = sizeof(half);
      } else {
        base = (char*)f[c].data();
        sz = sizeof(float);
      }
      fb.insert(p.channels[c], Imf::Slice::Make(c >= p.half_from ? Imf::HALF : Imf::FLOAT, base,
                                                dw.min, pw, ph, sz, sz * pw));
    }
    if (p.deep) {  // one sample a pixel, each channel's value read through a pointer
      std::vector<unsigned> counts(size_t(pw) * ph, 1);
      std::vector<std::vector<float*>> ptr(p.channels.size());
      Imf::DeepFrameBuffer dfb;
      dfb.insertSampleCountSlice(Imf::Slice::Make(Imf::UINT, counts.data(), dw.min, pw, ph,
                                                  sizeof(unsigned), sizeof(unsigned) * pw));
      for (size_t c = 0; c < p.channels.size(); ++c) {
        for (float& v : f[c]) ptr[c].push_back(&v);
        dfb.insert(p.channels[c],
                   Imf::DeepSlice(
                       Imf::FLOAT,
                       (char*)(ptr[c].data()) - (size_t(dw.min.y) * pw + dw.min.x) * sizeof(float*),
                       sizeof(float*), sizeof(float*) * pw, sizeof(float)));
      }
      Imf::DeepScanLineOutputPart part(out, int(k));
      part.setFrameBuffer(dfb);
      part.writePixels(ph);
    } else if (p.tile_w > 0) {
      Imf::TiledOutputPart part(out, int(k));
      part.setFrameBuffer(fb);
      part.writeTiles(0, part.numXTiles(0) - 1, 0, part.numYTiles(0) - 1, 0);
    } else {
      Imf::OutputPart part(out, int(k));
      part.setFrameBuffer(fb);
      part.writePixels(ph);
    }
  }
}

// `path`: a passes.json listing `files` (relative to it), file i shifted by (shift_x[i], 0), or
// unshifted where shift_x is empty.
inline void write_passes_json(const std::string& path, const std::vector<std::string>& files,
                              const std::vector<double>& shift_x = {}) {
  std::string json = "{\"passes\": [";
  for (size_t i = 0; i < files.size(); ++i)
    json += std::string(i ? ", " : "") + "{\"file\": \"" + files[i] + "\", \"shift\": [" +
            std::to_string(shift_x.empty() ? 0.0 : shift_x[i]) + ", 0]}";
  std::ofstream(path) << json << "]}";
}

}  // namespace testutil
