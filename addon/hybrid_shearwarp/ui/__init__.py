"""Settings, panels, menu entries and operators of the Blender add-on; each module lists its classes in
``CLASSES`` (and ``panels`` its menu entries in ``MENUS``)."""
