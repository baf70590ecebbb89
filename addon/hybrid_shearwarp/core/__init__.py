"""Pure-Python core of the package: scene types, rendering entry points, readers. Never imports bpy."""
