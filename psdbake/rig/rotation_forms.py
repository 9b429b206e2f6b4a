"""The rotation syntax's text forms as one line, for error messages and help text.

No numpy here: ``psdbake --help`` shows it in ``pose --joint``'s help at startup, and
:mod:`psdbake.rig.rotation` (which parses the forms) imports numpy.
"""

from __future__ import annotations

#: The text forms, for error messages and help text.
TEXT_FORMS = "euler:X,Y,Z[:ORDER] (degrees, ORDER e.g. XYZ), quat:x,y,z,w, axis:x,y,z,DEG, identity"
