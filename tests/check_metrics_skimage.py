#!/usr/bin/python3
"""Checks `shiftstack eval`'s PSNR and SSIM against scikit-image on the same 8-bit image pair.

The previews' PNG files hold exactly the sRGB 8-bit values that eval computes its PSNR and SSIM
on, so scikit-image reads the PNGs and eval reads the EXRs they came from."""
import json
import subprocess
import sys
import tempfile

import numpy as np
from skimage import io
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

binary = sys.argv[1]
with tempfile.TemporaryDirectory() as tmp:
    def sh(*args):
        subprocess.run([binary, *args], check=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)

    for name, seed, spp in (("a", "1", "2"), ("b", "2", "16")):
        sh("run", "--out", f"{tmp}/{name}", "--passes", "2", "--spp", spp, "--seed", seed,
           "--width", "72", "--height", "56", "--quiet")
    out = subprocess.run([binary, "eval", f"{tmp}/a/preview.exr", "--ref", f"{tmp}/b/preview.exr",
                          "--json"], check=True, stdout=subprocess.PIPE, text=True).stdout
    ours = json.loads(out)
    a = io.imread(f"{tmp}/a/preview.png").astype(np.float64)
    b = io.imread(f"{tmp}/b/preview.png").astype(np.float64)
    psnr = peak_signal_noise_ratio(b, a, data_range=255)
    ssim = structural_similarity(b, a, data_range=255, channel_axis=2, gaussian_weights=True,
                                 sigma=1.5, use_sample_covariance=False)
    print(f"shiftstack: PSNR {ours['psnr']:.6f} SSIM {ours['ssim']:.6f}")
    print(f"skimage:    PSNR {psnr:.6f} SSIM {ssim:.6f}")
    ok = abs(ours["psnr"] - psnr) < 1e-6 and abs(ours["ssim"] - ssim) < 1e-6
    if not 0.2 < ssim < 0.999:
        print("the image pair is too alike or too different to test anything")
        ok = False
    sys.exit(0 if ok else 1)
