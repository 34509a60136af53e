"""The OpenGL subpackage: the only part of gpubake that imports moderngl."""
