"""Render a jaxfilm run in Blender with Cycles: for artists who live in Blender.

Export the run as time-sampled USD, then run this script with Blender in the background::

    jaxfilm export RUN.h5 RUN.usdc
    blender -b -P examples/blender_cycles.py -- RUN.usdc OUT_DIR [--samples 64]
        [--size 800 600] [--frames FIRST LAST] [--elev 35] [--azim -60] [--gpu]

It imports the stage (``bpy.ops.wm.usd_import``: the film as one mesh whose points, faces and
primvars change at every time code, played by a Mesh Sequence Cache modifier, and the
substrate), gives the film a Cycles material that reads the exported per-vertex attributes
(``displayColor``: the look, paint tinted by rust and dust; ``roughness``) into a Principled
BSDF, with the pale primer on back faces (curled flakes show their underside) and a rough iron
substrate, adds a ground plane, a large area light, a soft grey world and a camera that frames
the film's bounding box, and renders every time code (one per saved frame) to
``OUT_DIR/frame_0000.png`` ... (or the ``--frames`` range, inclusive).

Also runs without Blender's application, with Blender as a Python module (``pip install bpy``,
Python 3.11): ``python examples/blender_cycles.py -- RUN.usdc OUT_DIR``. Checked that way with
bpy 5.2.3 on a 120-step, 600-face run exported to USD (four frames, 320 x 240, 16 samples,
about 10 s a frame on one CPU); the test suite does not install bpy (a large download), so it
only compiles this script and tests its argument parsing (``tests/test_examples.py``). If an
attribute name differs in your Blender version, look at the imported mesh's Attributes panel
and change ``COLOUR`` / ``ROUGHNESS`` below.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys

COLOUR = "displayColor"      # per-vertex look (linear RGB as written)
ROUGHNESS = "roughness"      # per-vertex roughness in [0, 1]
PRIMER = (0.70, 0.65, 0.50)  # jaxfilm.viz.look.UNDERSIDE (0.86, 0.83, 0.74) in linear RGB
IRON = (0.53, 0.51, 0.49)    # base colour of the bare metal (metallic 1)


def parse_args(argv: list[str]) -> argparse.Namespace:
    """The script's options: what follows ``--`` on Blender's command line (all of ``argv``
    when there is no ``--``)."""
    if "--" in argv:
        argv = argv[argv.index("--") + 1:]
    ap = argparse.ArgumentParser(prog="blender -b -P examples/blender_cycles.py --",
                                 description="Render a jaxfilm USD export with Cycles.")
    ap.add_argument("usd", help="a file written by jaxfilm export RUN.h5 OUT.usdc (or .usda)")
    ap.add_argument("out", help="folder for the PNG frames")
    ap.add_argument("--samples", type=int, default=64, help="Cycles samples per pixel")
    ap.add_argument("--size", type=int, nargs=2, default=(800, 600), metavar=("W", "H"))
    ap.add_argument("--frames", type=int, nargs=2, metavar=("FIRST", "LAST"),
                    help="time codes to render, inclusive (default: all)")
    ap.add_argument("--elev", type=float, default=35.0, help="camera elevation, degrees")
    ap.add_argument("--azim", type=float, default=-60.0, help="camera azimuth, degrees")
    ap.add_argument("--gpu", action="store_true", help="render on the GPU (Cycles device)")
    args = ap.parse_args(argv)
    if args.samples < 1:
        ap.error("--samples must be at least 1")
    if min(args.size) < 16:
        ap.error("--size: at least 16 pixels a side")
    return args


def film_material(bpy):
    """Principled BSDF reading the film's colour and roughness attributes; primer behind."""
    mat = bpy.data.materials.new("jaxfilm_paint")
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    paint = nodes.new("ShaderNodeBsdfPrincipled")
    primer = nodes.new("ShaderNodeBsdfPrincipled")
    colour = nodes.new("ShaderNodeAttribute")
    colour.attribute_type = "GEOMETRY"
    colour.attribute_name = COLOUR
    rough = nodes.new("ShaderNodeAttribute")
    rough.attribute_type = "GEOMETRY"
    rough.attribute_name = ROUGHNESS
    geometry = nodes.new("ShaderNodeNewGeometry")
    mix = nodes.new("ShaderNodeMixShader")
    links.new(colour.outputs["Color"], paint.inputs["Base Color"])
    links.new(rough.outputs["Fac"], paint.inputs["Roughness"])
    primer.inputs["Base Color"].default_value = (*PRIMER, 1.0)
    primer.inputs["Roughness"].default_value = 0.7
    links.new(geometry.outputs["Backfacing"], mix.inputs["Fac"])
    links.new(paint.outputs["BSDF"], mix.inputs[1])
    links.new(primer.outputs["BSDF"], mix.inputs[2])
    links.new(mix.outputs["Shader"], out.inputs["Surface"])
    return mat


def plain_material(bpy, name, colour, metallic, roughness):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (*colour, 1.0)
    bsdf.inputs["Metallic"].default_value = metallic
    bsdf.inputs["Roughness"].default_value = roughness
    return mat


def assign(obj, mat):
    obj.data.materials.clear()
    obj.data.materials.append(mat)


def world_box(objects):
    """(lo, hi) corners of the objects' bounding boxes in world space."""
    from mathutils import Vector

    pts = [o.matrix_world @ Vector(c) for o in objects for c in o.bound_box]
    lo = Vector([min(p[i] for p in pts) for i in range(3)])
    hi = Vector([max(p[i] for p in pts) for i in range(3)])
    return lo, hi


def main(argv=None) -> None:
    import bpy
    from mathutils import Vector

    args = parse_args(sys.argv if argv is None else argv)
    usd = pathlib.Path(args.usd).resolve()
    out = pathlib.Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=str(usd), set_frame_range=True)
    scene = bpy.context.scene
    meshes = [o for o in scene.objects if o.type == "MESH"]
    film = next((o for o in meshes if o.name.lower().startswith("film")), None)
    substrate = next((o for o in meshes if o.name.lower().startswith("substrate")), None)
    if film is None:
        sys.exit(f"{usd}: no Film mesh found (is it a jaxfilm export?)")
    for mod in film.modifiers:        # the time-sampled film: read its attributes every frame
        if mod.type == "MESH_SEQUENCE_CACHE" and hasattr(mod, "read_data"):
            mod.read_data = {d for d in ("VERT", "POLY", "UV", "COLOR", "ATTRIBUTES")
                             if d in type(mod).bl_rna.properties["read_data"].enum_items}
    assign(film, film_material(bpy))
    if substrate is not None:
        assign(substrate, plain_material(bpy, "jaxfilm_iron", IRON, 1.0, 0.45))

    lo, hi = world_box([o for o in (film, substrate) if o is not None])
    centre, radius = (lo + hi) / 2, max((hi - lo).length / 2, 1e-6)

    bpy.ops.mesh.primitive_plane_add(size=radius * 40,
                                     location=(centre.x, centre.y, lo.z - 0.002 * radius))
    assign(bpy.context.object, plain_material(bpy, "jaxfilm_ground", (0.35, 0.35, 0.35), 0.0,
                                              0.9))

    def direction(elev, azim):
        e, a = math.radians(elev), math.radians(azim)
        return Vector((math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)))

    def aim(obj, at):
        obj.rotation_euler = (at - obj.location).to_track_quat("-Z", "Y").to_euler()

    fov = math.radians(30.0)
    cam_data = bpy.data.cameras.new("jaxfilm_camera")
    cam_data.sensor_fit = "AUTO"
    cam_data.angle = fov
    cam_data.clip_start, cam_data.clip_end = radius * 0.01, radius * 100
    cam = bpy.data.objects.new("jaxfilm_camera", cam_data)
    scene.collection.objects.link(cam)
    cam.location = centre + direction(args.elev, args.azim) * (radius * 0.9 / math.sin(fov / 2))
    aim(cam, centre)
    scene.camera = cam

    light_data = bpy.data.lights.new("jaxfilm_key", type="AREA")
    light_data.size = 2 * radius
    light_data.energy = 15.0 * (5 * radius) ** 2     # watts: about the same look at any scale
    light = bpy.data.objects.new("jaxfilm_key", light_data)
    scene.collection.objects.link(light)
    light.location = centre + direction(min(args.elev + 35, 75), args.azim - 50) * radius * 5
    aim(light, centre)

    world = bpy.data.worlds.new("jaxfilm_world")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.35, 0.37, 0.42, 1)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.5
    scene.world = world

    scene.render.engine = "CYCLES"
    scene.cycles.samples = args.samples
    scene.cycles.device = "GPU" if args.gpu else "CPU"
    scene.render.resolution_x, scene.render.resolution_y = args.size
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    if args.frames:
        scene.frame_start, scene.frame_end = args.frames
    scene.render.filepath = str(out / "frame_")
    bpy.ops.render.render(animation=True)
    print(f"rendered frames {scene.frame_start} .. {scene.frame_end} of {usd} into {out}")


if __name__ == "__main__":
    main()
