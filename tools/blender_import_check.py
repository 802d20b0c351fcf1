"""Imports a duethoi `.glb` into Blender headless and checks what a user would see: one armature
per hand with its 16 bones and its own action, the object's parts as meshes, and, with the
scene's frame rate set from the file's extras, keys on frames 0 … frames − 1. Optionally renders
the middle frame (Workbench) to a PNG to look at the shading.

    blender -b --python-exit-code 1 --python tools/blender_import_check.py -- MOTION.glb [OUT.png]

Checked by hand with Debian's Blender 3.4 (docs/formats.md); not part of CI (its install takes
about six minutes). Debian's 3.4 importer uses ``numpy.bool``, gone from numpy ≥ 1.24: restored
below before the import.
"""
import json
import struct
import sys

import bpy
import numpy

if not hasattr(numpy, "bool"):
    numpy.bool = bool

args = sys.argv[sys.argv.index("--") + 1:]
path = args[0]
with open(path, "rb") as f:
    data = f.read()
length = struct.unpack_from("<I", data, 12)[0]
extras = json.loads(data[20:20 + length])["scenes"][0]["extras"]
fps, frames = extras["fps"], extras["frames"]

bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
scene.render.fps = round(fps)  # before the import: the importer places keys by it
bpy.ops.import_scene.gltf(filepath=path)

armatures = sorted(o.name for o in scene.objects if o.type == "ARMATURE")
assert armatures == ["left_hand", "right_hand"], armatures
for name in armatures:
    arm = scene.objects[name]
    assert len(arm.data.bones) == 16, (name, len(arm.data.bones))
    action = arm.animation_data.action if arm.animation_data else None
    assert action is not None, f"{name} has no action"
    lo, hi = action.frame_range
    assert abs(lo) < 1e-3 and abs(hi - (frames - 1)) < 1e-3, (name, action.name, lo, hi)
    print(f"{name}: {len(arm.data.bones)} bones, action {action.name} on frames {lo:g}–{hi:g}")
meshes = sorted(o.name for o in scene.objects if o.type == "MESH")
print("meshes:", meshes)
skinned = [o for o in scene.objects if o.type == "MESH" and o.find_armature() is not None]
assert sorted(o.find_armature().name for o in skinned) == armatures, [o.name for o in skinned]
print("extras:", {k: scene[k] for k in ("fps", "frames", "text", "object") if k in scene})

if len(args) > 1:
    scene.frame_start, scene.frame_end = 0, frames - 1
    scene.frame_set(frames // 2)
    bpy.ops.object.camera_add(location=(0.55, -0.75, 0.6))
    cam = bpy.context.object
    target = bpy.data.objects.new("target", None)
    scene.collection.objects.link(target)
    track = cam.constraints.new("TRACK_TO")
    track.target, track.track_axis, track.up_axis = target, "TRACK_NEGATIVE_Z", "UP_Y"
    scene.camera = cam
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = 640, 480
    scene.render.filepath = args[1]
    bpy.ops.render.render(write_still=True)
    print("rendered", args[1])
print("OK")
