"""Blender (Cycles, CPU) as a benchmark peer: bake selected-to-active the way a technical
artist would, headless, and time each step.

Run with the Python that has the ``bpy`` module (Blender 5.0.1 as a module), not the project's:

    /work/bpyvenv/bin/python bench/blender_peer.py --dense DENSE.obj --low LOW.obj \
        --out DIR --size 2048 [--maps normal_ts,normal_os,height] [--samples 1] \
        [--ao-samples N] [--ao-distance D] [--margin 4] [--extrusion D] \
        [--max-ray-distance D] [--threads N] [--smooth-dense] [--save npy|images]

DENSE is an OBJ or a PLY (a PLY's vertex colours, 8-bit sRGB, are imported as a colour
attribute). ``--maps`` takes any of normal_ts, normal_os, height, base_color and ao, baked in
that order whatever order they are given in:

* ``base_color``: Cycles' DIFFUSE bake, colour only (``pass_filter={'COLOR'}``), of a material
  on the dense mesh whose Principled BSDF base colour is its colour attribute.
* ``ao``: Cycles' AO bake with ``--ao-samples`` samples per texel (one occlusion ray each,
  cosine-weighted) reaching ``--ao-distance`` (``world.light_settings.distance``). Blender hides
  the active low-poly while it bakes selected-to-active, so only the dense mesh occludes.

Every other bake uses ``--samples``.

With ``--save images`` it writes what bake writes and nothing else: ``normal_ts.png`` and
``normal_os.png`` (16-bit, linear), ``height.exr`` (float) and ``height.png`` (16-bit,
normalised to the height's range), ``base_color.png`` (8-bit sRGB, RGB) and ``ao.png``
(16-bit grey, linear). By default (``--save npy``) it writes into DIR, as .npy
(maps float32, masks bool; alpha is dropped, it varies from run to run). Row 0 is the top of
the image (v = 1), column 0 is u = 0: texel (r, c) is sampled at its
centre u = (c + 0.5) / S, v = 1 - (r + 0.5) / S. Texels with no data are 0.

* ``normal_ts.npy``  (S, S, 3): tangent-space normal as Blender stores it, ``0.5 * n + 0.5``
  (swizzle +X +Y +Z, i.e. OpenGL-style green up), linear (no colour transform).
* ``normal_os.npy``  (S, S, 3): object-space normal of the dense surface, ``0.5 * n + 0.5``.
* ``height.npy``     (S, S): signed distance along the low-poly's normal from the low-poly to
  the dense surface, in object units; positive where the dense surface is outside. Exact on
  ``hit`` texels, then padded 4 px here (mean of already-filled 8-neighbours, ring by ring).
* ``base_color.npy`` (S, S, 3): the dense mesh's colour at the hit, linear light.
* ``ao.npy``         (S, S): unoccluded fraction, 1 = open.
* ``hit.npy``        (S, S) bool: texel centre inside a UV triangle of the low-poly and the
  ray from the cage found the dense surface (no margin): compare maps on these texels.
* ``covered.npy``    (S, S) bool: texels of the first map Blender wrote: ``hit`` plus its
  margin ('Adjacent Faces'), which also fills holes where a ray missed. Elsewhere 0.

``hit.npy`` needs the height bakes. Cycles has no height bake: height comes from three more
bakes, the dense surface's position selected-to-active, and the low-poly's own position and
object-space normal, combined as ``dot(p_dense - p_low, n_low)``.

Prints one JSON line with the timings (seconds) on stdout; Blender's own chatter goes to stderr.
"""

import time

T0 = time.perf_counter()

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402

import bpy  # noqa: E402
import numpy as np  # noqa: E402

MARGIN_PX = 4
# The maps this peer bakes, in the order it bakes them (bake's own order, base_color last).
MAPS = ("normal_ts", "normal_os", "height", "ao", "base_color")
# Cycles' bake type and extra bake arguments of each selected-to-active map but height.
BAKES: dict[str, tuple[str, dict]] = {
    "normal_ts": ("NORMAL", {"normal_space": "TANGENT"}),
    "normal_os": ("NORMAL", {"normal_space": "OBJECT"}),
    "ao": ("AO", {}),
    "base_color": ("DIFFUSE", {"pass_filter": {"COLOR"}}),
}


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dense", required=True, help="dense (high-poly) OBJ or PLY")
    p.add_argument("--low", required=True, help="low-poly OBJ with vt (and vn)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--size", type=int, default=2048, help="map width and height in texels")
    p.add_argument("--maps", default="normal_ts,normal_os,height", help=f"maps to bake, of {','.join(MAPS)}")
    p.add_argument("--samples", type=int, default=1, help="Cycles samples per texel (all bakes but ao)")
    p.add_argument("--ao-samples", type=int, default=0, help="Cycles samples per texel of ao (0: --samples)")
    p.add_argument(
        "--ao-distance", type=float, default=0.0, help="ao: how far a surface occludes (0: the dense diagonal / 10)"
    )
    p.add_argument("--margin", type=int, default=MARGIN_PX, help="bake margin in texels ('Adjacent Faces')")
    p.add_argument("--extrusion", type=float, default=0.0, help="cage_extrusion (object units)")
    p.add_argument("--max-ray-distance", type=float, default=0.0, help="max_ray_distance (0: unlimited)")
    p.add_argument("--threads", type=int, default=0, help="render threads (0: all cores)")
    p.add_argument(
        "--save",
        choices=["npy", "images"],
        default="npy",
        help="npy: float arrays and masks for comparison; images: the files bake writes (16-bit PNG "
        "normals and ao, EXR and 16-bit PNG height, 8-bit sRGB PNG base colour)",
    )
    p.add_argument(
        "--smooth-dense",
        action="store_true",
        help="shade the dense mesh smooth (an OBJ without vn or 's 1' imports flat)",
    )
    args = p.parse_args(argv)
    asked = [m for m in args.maps.split(",") if m]
    unknown = sorted(set(asked) - set(MAPS))
    if unknown or not asked:
        p.error(f"--maps: unknown {','.join(unknown) or '(none given)'}; choose from {','.join(MAPS)}")
    args.maps = [m for m in MAPS if m in asked]
    args.ao_samples = args.ao_samples or args.samples
    return args


def import_mesh(path: str) -> bpy.types.Object:
    """Import one OBJ or PLY with object space = file space; join it into one object if it splits."""
    before = set(bpy.data.objects)
    if path.lower().endswith(".ply"):
        bpy.ops.wm.ply_import(filepath=path, forward_axis="Y", up_axis="Z", import_colors="SRGB")
    else:
        bpy.ops.wm.obj_import(filepath=path, forward_axis="Y", up_axis="Z")
    new = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
    if not new:
        raise SystemExit(f"no mesh imported from {path}")
    if len(new) > 1:
        bpy.ops.object.select_all(action="DESELECT")
        for o in new:
            o.select_set(True)
        bpy.context.view_layer.objects.active = new[0]
        bpy.ops.object.join()
    return new[0]


def new_image(name: str, size: int, colorspace: str = "Non-Color") -> bpy.types.Image:
    """A float image to bake into; ``Non-Color`` holds raw values, ``Linear Rec.709`` colours."""
    img = bpy.data.images.new(name, width=size, height=size, alpha=True, float_buffer=True)
    img.colorspace_settings.name = colorspace
    # NaN marks texels the bake never writes (Blender only writes inside its mask).
    img.pixels.foreach_set(np.full(size * size * 4, np.nan, dtype=np.float32))
    return img


def colour_material(dense: bpy.types.Object) -> None:
    """Give the dense mesh one material whose base colour is its colour attribute."""
    attributes = dense.data.color_attributes
    if not len(attributes):
        raise SystemExit("base_color needs the dense mesh's vertex colours (none imported)")
    mat = bpy.data.materials.new("dense_colour")
    if mat.node_tree is None:  # Blender < 5 creates materials without nodes
        mat.use_nodes = True
    nodes = mat.node_tree.nodes
    bsdf = next(n for n in nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    colour = nodes.new("ShaderNodeVertexColor")
    colour.layer_name = attributes.active_color_name or attributes[0].name
    mat.node_tree.links.new(colour.outputs["Color"], bsdf.inputs["Base Color"])
    # The Principled BSDF's dielectric coat takes about 4 % of the light from the diffuse layer
    # below it, and the DIFFUSE colour pass reports what is left: no specular, the base colour.
    bsdf.inputs["Specular IOR Level"].default_value = 0.0
    dense.data.materials.clear()
    dense.data.materials.append(mat)


def select(objects: list[bpy.types.Object], active: bpy.types.Object) -> None:
    for o in bpy.context.view_layer.objects:
        o.select_set(o in objects)
    bpy.context.view_layer.objects.active = active


def save_images(images: dict, height: np.ndarray | None, args: argparse.Namespace) -> None:
    """Write what a user keeps, as bake writes it: 16-bit PNG normals and ao, EXR and 16-bit
    PNG height, 8-bit sRGB PNG base colour.

    Colour management is overridden (Standard view, sRGB display, no dither) so raw values are
    written as baked and the linear base colour is sRGB-encoded, as bake encodes it.
    """
    scene = bpy.context.scene
    scene.render.dither_intensity = 0.0  # 8-bit output is otherwise dithered with noise
    settings = scene.render.image_settings
    settings.color_management = "OVERRIDE"
    settings.display_settings.display_device = "sRGB"
    settings.view_settings.view_transform = "Standard"
    settings.view_settings.look = "None"
    settings.view_settings.exposure = 0.0
    settings.view_settings.gamma = 1.0
    settings.linear_colorspace_settings.name = "Non-Color"
    for name, depth, mode in (("normal_ts", "16", "RGB"), ("normal_os", "16", "RGB"), ("base_color", "8", "RGB")):
        if name in images:
            settings.file_format, settings.color_depth, settings.color_mode = "PNG", depth, mode
            images[name].save_render(os.path.join(args.out, name + ".png"), scene=scene)
    if "ao" in images:
        settings.file_format, settings.color_depth, settings.color_mode = "PNG", "16", "BW"
        images["ao"].save_render(os.path.join(args.out, "ao.png"), scene=scene)
    if height is None:
        return
    size = args.size
    lo, hi = float(height.min()), float(height.max())
    span = hi - lo if hi > lo else 1.0
    for name, values, fmt, depth in (
        ("height.exr", height, "OPEN_EXR", "32"),
        ("height.png", (height - lo) / span, "PNG", "16"),
    ):
        image = bpy.data.images.new(name, size, size, alpha=False, float_buffer=True)
        image.colorspace_settings.name = "Non-Color"
        rgba = np.ones((size, size, 4), np.float32)
        rgba[..., :3] = values[::-1, :, None]  # Blender's rows run bottom to top
        image.pixels.foreach_set(rgba.ravel())
        settings.file_format, settings.color_depth = fmt, depth
        settings.color_mode = "BW"
        image.save_render(os.path.join(args.out, name), scene=scene)


def bake(
    image: bpy.types.Image,
    node: bpy.types.ShaderNodeTexImage,
    kind: str,
    args: argparse.Namespace,
    selected_to_active: bool,
    normal_space: str = "TANGENT",
    margin: int | None = None,
    **extra: object,
) -> np.ndarray:
    """Bake one map into ``image``; return its RGB as (S, S, 3) float32, row 0 at the top."""
    node.image = image
    kw: dict = dict(
        type=kind,
        width=args.size,
        height=args.size,
        margin=args.margin if margin is None else margin,
        margin_type="ADJACENT_FACES",
        use_selected_to_active=selected_to_active,
        use_clear=False,
        target="IMAGE_TEXTURES",
        save_mode="INTERNAL",
        **extra,
    )
    if selected_to_active:
        kw.update(
            cage_extrusion=args.extrusion,
            max_ray_distance=args.max_ray_distance,
            use_cage=False,
        )
    if kind == "NORMAL":
        kw.update(normal_space=normal_space, normal_r="POS_X", normal_g="POS_Y", normal_b="POS_Z")
    result = bpy.ops.object.bake(**kw)
    if "FINISHED" not in result:
        raise SystemExit(f"bake {kind} failed: {result}")
    px = np.zeros(args.size * args.size * 4, dtype=np.float32)
    image.pixels.foreach_get(px)
    # Blender's rows run bottom (v = 0) to top; the alpha channel is not reliable: drop it.
    return px.reshape(args.size, args.size, 4)[::-1, :, :3].copy()


def pad(img: np.ndarray, valid: np.ndarray, margin: int) -> np.ndarray:
    """Grow ``img`` by ``margin`` texels out of ``valid``: each ring takes the mean of its
    valid 8-neighbours (Blender's 'Extend' margin, roughly). Texels left over are 0."""
    out = np.where(valid, img, 0.0).astype(np.float32)
    valid = valid.copy()
    h, w = img.shape
    for _ in range(margin):
        vp = np.pad(valid, 1)
        op = np.pad(out, 1)
        acc = np.zeros((h, w), dtype=np.float32)
        cnt = np.zeros((h, w), dtype=np.float32)
        for dy in (0, 1, 2):
            for dx in (0, 1, 2):
                if dy == 1 and dx == 1:
                    continue
                m = vp[dy : dy + h, dx : dx + w]
                acc += np.where(m, op[dy : dy + h, dx : dx + w], 0.0)
                cnt += m
        grow = ~valid & (cnt > 0)
        out[grow] = acc[grow] / cnt[grow]
        valid |= grow
    return out


def main(argv: list[str]) -> None:
    args = parse_args(argv)
    # Blender prints progress on stdout (from C): send it to stderr, keep stdout for the JSON.
    sys.stdout.flush()
    json_out = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    os.makedirs(args.out, exist_ok=True)
    if args.extrusion <= 0.0:
        print(
            "warning: --extrusion 0: rays start on the low-poly and only go inward, so detail "
            "outside it is missed (the ray hits whatever lies behind)",
            file=sys.stderr,
        )
    t: dict[str, float] = {}

    s = time.perf_counter()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    dense = import_mesh(args.dense)
    low = import_mesh(args.low)
    t["import"] = time.perf_counter() - s

    s = time.perf_counter()
    if not low.data.uv_layers:
        raise SystemExit(f"{args.low} has no UVs (vt)")
    if args.smooth_dense:
        dense.data.shade_smooth()
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = args.samples
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.use_denoising = False
    scene.cycles.seed = 0
    if args.threads > 0:
        scene.render.threads_mode = "FIXED"
        scene.render.threads = args.threads
    else:
        scene.render.threads_mode = "AUTO"
    threads = scene.render.threads
    ao_distance = args.ao_distance
    if "ao" in args.maps:
        if ao_distance <= 0.0:
            corners = np.array([dense.matrix_world @ v.co for v in dense.data.vertices])
            ao_distance = float(np.linalg.norm(corners.max(axis=0) - corners.min(axis=0))) / 10.0
        # Cycles' AO pass reaches the world's AO distance.
        scene.world = bpy.data.worlds.new("ao")
        scene.world.light_settings.distance = ao_distance
    if "base_color" in args.maps:
        colour_material(dense)

    # The low-poly gets one material whose active node is the image to bake into.
    mat = bpy.data.materials.new("bake_target")
    if mat.node_tree is None:  # Blender < 5 creates materials without nodes
        mat.use_nodes = True
    node = mat.node_tree.nodes.new("ShaderNodeTexImage")
    mat.node_tree.nodes.active = node
    low.data.materials.clear()
    low.data.materials.append(mat)
    names = [m for m in args.maps if m != "height"]
    if "height" in args.maps:
        names += ["p_dense", "p_low", "n_low"]
    images = {
        name: new_image(name, args.size, "Linear Rec.709" if name == "base_color" else "Non-Color") for name in names
    }
    t["setup"] = time.perf_counter() - s

    baked: dict[str, np.ndarray] = {}
    height = hit = None
    for name in args.maps:
        select([dense, low], low)
        s = time.perf_counter()
        if name == "height":
            # Margin 0 here: Blender's margin also fills the holes where a ray missed, from other
            # texels, so a padded p_dense no longer lines up with p_low. Pad the height afterwards.
            p_dense = bake(images["p_dense"], node, "POSITION", args, True, margin=0)
            select([low], low)
            p_low = bake(images["p_low"], node, "POSITION", args, False, margin=0)
            n_low = bake(images["n_low"], node, "NORMAL", args, False, "OBJECT", margin=0)
            hit = np.isfinite(p_dense).all(axis=2) & np.isfinite(p_low).all(axis=2)
            n = np.where(hit[..., None], 2.0 * n_low - 1.0, 0.0)
            n /= np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-12)
            d = np.where(hit[..., None], p_dense - p_low, 0.0)
            height = pad(np.einsum("ijk,ijk->ij", d, n).astype(np.float32), hit, args.margin)
        else:
            kind, extra = BAKES[name]
            scene.cycles.samples = args.ao_samples if name == "ao" else args.samples
            baked[name] = bake(images[name], node, kind, args, True, **extra)
        t[f"bake_{name}"] = time.perf_counter() - s
    covered = np.isfinite(baked[names[0]]).all(axis=2) if baked else hit

    s = time.perf_counter()
    if args.save == "images":
        save_images({k: images[k] for k in baked}, height, args)
    else:
        for name, arr in baked.items():
            arr = np.where(np.isfinite(arr), arr, 0.0)
            np.save(os.path.join(args.out, name + ".npy"), arr[..., 0] if name == "ao" else arr)
        if height is not None:
            np.save(os.path.join(args.out, "height.npy"), height)
            np.save(os.path.join(args.out, "hit.npy"), hit)
        np.save(os.path.join(args.out, "covered.npy"), covered)
    t["save"] = time.perf_counter() - s
    t["total"] = time.perf_counter() - T0
    record = {
        "seconds": {k: round(v, 4) for k, v in t.items()},
        "size": args.size,
        "blender": bpy.app.version_string,
        "threads": threads,
        "samples": args.samples,
        "maps": args.maps,
    }
    if "ao" in args.maps:
        record["ao"] = {"samples": args.ao_samples, "distance": ao_distance}
    print(json.dumps(record), file=json_out, flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
