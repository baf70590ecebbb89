"""Settings, panels and operators of the Blender add-on; each module lists its classes in ``CLASSES``."""
