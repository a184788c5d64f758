"""lipanim: video of a mouth to 3D lip animation (Adachi & Tanaka's homotopy method).

Conventions (SPEC §2): model space is right-handed, +Y up, +Z out of the face, metres;
time in seconds (float64); markers in the order of ``lipanim.markers.MARKER_NAMES``.
"""

__version__ = "0.1.0"
