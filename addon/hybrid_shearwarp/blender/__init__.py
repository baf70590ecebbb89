"""The Blender layer: scene export from the evaluated depsgraph, the render engine, the image write-back.

Everything here imports ``bpy``; the package root never imports this subpackage except from ``register()``.
"""
