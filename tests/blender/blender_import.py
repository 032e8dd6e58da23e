"""Run by Blender's Python (the ``bpy`` module in ``.venv-blender``), not by pytest: import a groom file the
way a user would and print, as one JSON line, what arrived in the scene.

    python blender_import.py FILE [SCALE]

``.usd*`` goes through Blender's USD importer (guides included), ``.abc`` through its Alembic importer with
``SCALE`` (0.01 for centimetres). For every object: its type, curve and point counts, world-space bounding
box size in metres, and its attributes (name, domain, type).
"""

import json
import sys

import bpy
from mathutils import Vector


def main() -> None:
    path = sys.argv[1]
    scale = float(sys.argv[2]) if len(sys.argv) > 2 else 1.0
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if path.lower().endswith(".abc"):
        result = bpy.ops.wm.alembic_import(filepath=path, scale=scale)
    else:
        result = bpy.ops.wm.usd_import(filepath=path, import_guide=True)
    bpy.context.view_layer.update()
    objects = []
    for ob in bpy.data.objects:
        entry = {"name": ob.name, "type": ob.type}
        if ob.type in ("CURVES", "MESH"):
            corners = [ob.matrix_world @ Vector(c) for c in ob.bound_box]
            lo = [min(c[i] for c in corners) for i in range(3)]
            hi = [max(c[i] for c in corners) for i in range(3)]
            entry["size_m"] = [hi[i] - lo[i] for i in range(3)]
            entry["attributes"] = [[a.name, a.domain, a.data_type] for a in ob.data.attributes]
        if ob.type == "CURVES":
            entry["curves"] = len(ob.data.curves)
            entry["points"] = len(ob.data.points)
            st = ob.data.attributes.get("st")
            if st is not None and st.data_type == "FLOAT2" and len(st.data):
                entry["st_first"] = list(st.data[0].vector)
        if ob.type == "MESH":
            entry["faces"] = len(ob.data.polygons)
            entry["uv_maps"] = [uv.name for uv in ob.data.uv_layers]
        objects.append(entry)
    print("GROOM-JSON " + json.dumps({"result": sorted(result), "objects": objects}))


main()
