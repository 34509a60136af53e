"""File formats: one module per format (glTF in; VRML97, X3D, glTF out; images)."""
