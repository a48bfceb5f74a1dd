# builtin:cornell (src/render/builtin_scenes.cpp) rebuilt in Blender for Cycles, CPU: the same box,
# materials, light, camera, resolution, samples and bounce limit, rendered once and timed.
# Run by scripts/bench_render_vs_cycles.sh:
#   blender -b --factory-startup --python scripts/cycles_cornell.py -- \
#     --width W --height H --spp S --threads T --seed K --out FILE.exr
# Prints "cycles_render_s SECONDS" (the render call alone: scene sync, BVH build, path tracing and
# writing FILE.exr, not Blender's start-up) and "cycles_samples N".
# With `--passes N [--shift hammersley-centred|hammersley|none] --out DIR` (scripts/bench_cycles_passes.sh): N passes
# with shiftstack's camera shifts, seeds K .. K + N - 1 and Cycles' Depth and Denoising AOVs, as
# DIR/pass_NNNN.exr (multilayer) and DIR/passes.json for `shiftstack filter`.
#
# Mapping: shiftstack's scenes are y-up with the camera on +z; Blender is z-up, so a point
# (x, y, z) goes to (x, -z, y) (a rotation). What differs, and why:
# - the spheres are smooth-shaded UV spheres (128 x 64 faces), not analytic spheres;
# - the metal is Cycles' GGX Glossy BSDF, roughness sqrt(0.15) (Cycles squares it into the GGX
#   alpha; shiftstack's alpha is 0.15) and the albedo as a colour tint, not Schlick's Fresnel;
# - the pixel filter is Cycles' box, which samples the pixel's square whatever its width, as
#   shiftstack does (160x120, 256 spp at widths 0.01 and 1: 27 of 19,200 pixels differ, by at most
#   4e-4); Cycles' default is a 1.5 px Blackman-Harris;
# - the light emits from its lower face only, as in shiftstack (Cycles' emission is two-sided, so
#   the back face is masked with the Backfacing output).
import argparse
import json
import math
import os
import sys
import time

import bpy


def parse():
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    p = argparse.ArgumentParser()
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--spp", type=int, default=64)
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-depth", type=int, default=8)
    p.add_argument("--passes", type=int, default=0,
                   help="render this many passes into the folder --out (multilayer EXR with "
                        "Depth, Denoising Normal and Denoising Albedo) and write --out/passes.json")
    p.add_argument("--shift", choices=["hammersley-centred", "hammersley", "none"],
                   default="hammersley-centred",
                   help="with --passes: sub-pixel camera shift of each pass (shiftstack's)")
    p.add_argument("--shift-scale", type=float, default=1.0,
                   help="with --passes: multiplies the camera shift put into Blender (-1 flips "
                        "it; for checking the sign convention), not the one written to passes.json")
    p.add_argument("--out", required=True)
    return p.parse_args(argv)


def radical_inverse2(i):
    r, f = 0.0, 0.5
    while i:
        if i & 1:
            r += f
        i >>= 1
        f *= 0.5
    return r


def hammersley_shift(j, n, centred):  # src/core/pass_meta.cpp: pixels, x right, y down
    c = 0.5
    if centred:
        ri = [radical_inverse2(k) for k in range(n)]
        c = max(sum(ri) / n, max(ri) - 0.5 + 2.0 ** -20)
    return ((j + 0.5) / n - 0.5, radical_inverse2(j) - c)


def b(v):  # shiftstack (x, y, z) -> Blender (x, -z, y)
    return (v[0], -v[2], v[1])


def node_material(name, build):
    m = bpy.data.materials.new(name)
    m.use_nodes = True
    nt = m.node_tree
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(build(nt), out.inputs["Surface"])
    return m


def diffuse(name, rgb):
    def build(nt):
        d = nt.nodes.new("ShaderNodeBsdfDiffuse")
        d.inputs["Color"].default_value = (*rgb, 1.0)
        d.inputs["Roughness"].default_value = 0.0  # Lambert
        return d.outputs["BSDF"]
    return node_material(name, build)


def checker(name, c1, c2, scale):
    def build(nt):
        uv = nt.nodes.new("ShaderNodeTexCoord")
        t = nt.nodes.new("ShaderNodeTexChecker")
        t.inputs["Color1"].default_value = (*c1, 1.0)
        t.inputs["Color2"].default_value = (*c2, 1.0)
        t.inputs["Scale"].default_value = scale
        nt.links.new(uv.outputs["UV"], t.inputs["Vector"])
        d = nt.nodes.new("ShaderNodeBsdfDiffuse")
        d.inputs["Roughness"].default_value = 0.0
        nt.links.new(t.outputs["Color"], d.inputs["Color"])
        return d.outputs["BSDF"]
    return node_material(name, build)


def metal(name, rgb, alpha):
    def build(nt):
        g = nt.nodes.new("ShaderNodeBsdfGlossy")
        g.distribution = "GGX"
        g.inputs["Color"].default_value = (*rgb, 1.0)
        g.inputs["Roughness"].default_value = math.sqrt(alpha)
        return g.outputs["BSDF"]
    return node_material(name, build)


def glass(name, ior):
    def build(nt):
        g = nt.nodes.new("ShaderNodeBsdfGlass")
        g.distribution = "SHARP"
        g.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
        g.inputs["IOR"].default_value = ior
        return g.outputs["BSDF"]
    return node_material(name, build)


def light(name, radiance):
    def build(nt):
        e = nt.nodes.new("ShaderNodeEmission")
        peak = max(radiance)
        e.inputs["Color"].default_value = (*(c / peak for c in radiance), 1.0)
        e.inputs["Strength"].default_value = peak
        black = nt.nodes.new("ShaderNodeBsdfDiffuse")
        black.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
        geo = nt.nodes.new("ShaderNodeNewGeometry")
        mix = nt.nodes.new("ShaderNodeMixShader")
        nt.links.new(geo.outputs["Backfacing"], mix.inputs["Fac"])
        nt.links.new(e.outputs["Emission"], mix.inputs[1])
        nt.links.new(black.outputs["BSDF"], mix.inputs[2])
        return mix.outputs["Shader"]
    return node_material(name, build)


def quad(name, mat, p0, p1, p2, p3):
    me = bpy.data.meshes.new(name)
    me.from_pydata([b(p0), b(p1), b(p2), b(p3)], [], [(0, 1, 2, 3)])
    uv = me.uv_layers.new()
    for loop, coord in zip(me.loops, [(0, 0), (1, 0), (1, 1), (0, 1)]):
        uv.data[loop.index].uv = coord
    me.materials.append(mat)
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)


def sphere(name, mat, centre, radius):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=128, ring_count=64, radius=radius,
                                         location=b(centre))
    ob = bpy.context.active_object
    ob.name = name
    bpy.ops.object.shade_smooth()
    ob.data.materials.append(mat)


def main():
    a = parse()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    s = bpy.context.scene

    white = diffuse("white", (0.73, 0.73, 0.73))
    red = diffuse("red", (0.63, 0.065, 0.05))
    green = diffuse("green", (0.14, 0.45, 0.091))
    floor = checker("checker", (0.85, 0.82, 0.75), (0.12, 0.12, 0.14), 8.0)
    lamp = light("light", (17.0, 12.0, 4.0))
    gold = metal("metal", (0.95, 0.93, 0.88), 0.15)
    clear = glass("glass", 1.5)

    quad("floor", floor, (-1, -1, 1), (1, -1, 1), (1, -1, -1), (-1, -1, -1))
    quad("ceiling", white, (-1, 1, -1), (1, 1, -1), (1, 1, 1), (-1, 1, 1))
    quad("back", white, (-1, -1, -1), (1, -1, -1), (1, 1, -1), (-1, 1, -1))
    quad("left", red, (-1, -1, 1), (-1, -1, -1), (-1, 1, -1), (-1, 1, 1))
    quad("right", green, (1, -1, -1), (1, -1, 1), (1, 1, 1), (1, 1, -1))
    h, q = 0.995, 0.25
    quad("light", lamp, (-q, h, -q), (q, h, -q), (q, h, q), (-q, h, q))
    sphere("metal_sphere", gold, (-0.45, -0.6, -0.35), 0.4)
    sphere("glass_sphere", clear, (0.45, -0.62, 0.3), 0.38)

    cam = bpy.data.cameras.new("camera")
    cam.sensor_fit = "VERTICAL"
    cam.angle_y = math.radians(39.0)
    cob = bpy.data.objects.new("camera", cam)
    cob.location = b((0.0, 0.0, 3.9))
    cob.rotation_euler = (math.pi / 2, 0.0, 0.0)  # looks along +y (shiftstack's -z), z up
    s.collection.objects.link(cob)
    s.camera = cob

    world = bpy.data.worlds.new("black")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    s.world = world

    r, c = s.render, s.cycles
    r.engine = "CYCLES"
    c.device = "CPU"
    r.resolution_x, r.resolution_y, r.resolution_percentage = a.width, a.height, 100
    c.samples = a.spp
    c.use_adaptive_sampling = False
    c.use_denoising = False
    c.seed = a.seed
    c.max_bounces = c.diffuse_bounces = c.glossy_bounces = a.max_depth
    c.transmission_bounces = c.transparent_max_bounces = a.max_depth
    c.volume_bounces = 0
    c.caustics_reflective = c.caustics_refractive = True
    c.blur_glossy = 0.0
    c.sample_clamp_direct = c.sample_clamp_indirect = 0.0
    c.pixel_filter_type = "BOX"
    c.filter_width = 0.01
    c.use_auto_tile = False
    if a.threads > 0:
        r.threads_mode = "FIXED"
        r.threads = a.threads
    r.image_settings.file_format = "OPEN_EXR"
    r.image_settings.color_depth = "32"
    r.image_settings.exr_codec = "ZIP"
    r.filepath = a.out
    s.view_settings.view_transform = "Standard"

    if a.passes > 0:
        render_passes(a, s, cam)
        return
    t0 = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    t1 = time.perf_counter()
    print(f"cycles_render_s {t1 - t0:.3f}")
    print(f"cycles_samples {a.width * a.height * a.spp}")


def render_passes(a, s, cam):
    """N passes as shiftstack would render them, for `shiftstack filter OUT/passes.json`: each with
    its own seed and camera shift. Blender's shift is in units of the sensor's fitted dimension
    (the height here: sensor_fit VERTICAL), y up; a shift of (sx, sy) pixels makes pixel q see
    what the unshifted camera sees at q + (sx, sy)."""
    vl = s.view_layers[0]
    vl.use_pass_z = True
    vl.cycles.denoising_store_passes = True  # Denoising Normal, Denoising Albedo
    s.render.image_settings.file_format = "OPEN_EXR_MULTILAYER"
    s.render.image_settings.color_depth = "32"
    s.render.image_settings.exr_codec = "ZIP"
    os.makedirs(a.out, exist_ok=True)
    entries = []
    t0 = time.perf_counter()
    for j in range(a.passes):
        sx, sy = (0.0, 0.0) if a.shift == "none" else \
            hammersley_shift(j, a.passes, a.shift == "hammersley-centred")
        cam.shift_x = a.shift_scale * sx / a.height
        cam.shift_y = -a.shift_scale * sy / a.height
        s.cycles.seed = a.seed + j
        name = "pass_%04d.exr" % j
        s.render.filepath = os.path.join(a.out, name)
        bpy.ops.render.render(write_still=True)
        entries.append({"file": name, "shift": [sx, sy]})
    t1 = time.perf_counter()
    with open(os.path.join(a.out, "passes.json"), "w") as f:
        json.dump({"passes": entries}, f, indent=1)
    print(f"cycles_render_s {t1 - t0:.3f}")
    print(f"cycles_samples {a.width * a.height * a.spp * a.passes}")


main()
